"""Synthetic scenes for the tracers: rectified views with the filter, potential and solver run on
them, and the paper's scores (Tables III-IV). Used by tests/plugins/tracers/test_accuracy.py and
bench/tracers.py."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from suturekit.framework.plugin import StageContext
from suturekit.framework.stereo import Rectification
from suturekit.framework.synth import generate_scene
from suturekit.plugins.filters.frangi import Frangi, FrangiParams
from suturekit.plugins.solvers import arrival_time
from suturekit.plugins.solvers.early_stop import source_component
from suturekit.plugins.tracers._common import valid_region


class OutOfFrame(Exception):
    """The truth thread does not lie inside the rectified image (nothing to trace)."""


@dataclass
class View:
    """One rectified view ready for a tracer, with its truth in rectified pixels."""

    name: str
    time: np.ndarray
    response: np.ndarray
    mask: np.ndarray
    tip: np.ndarray
    end: np.ndarray
    centerline: np.ndarray
    shape: tuple[int, int]
    valid: np.ndarray | None = None


STOPS = ("component", "mask")


def prepare_view(
    scene, view: str, *, filter_params: dict | None = None, scheme: str = "mfmm", stop: str = "component"
) -> View:
    """Rectify one view and run the pipeline's stages before the tracer on it: the Frangi filter
    plugin (polarity from the truth tip, unless ``filter_params`` say otherwise; they may also set
    the potential's s, xi, w, the mask threshold, grey) and the solver from the tip, stopping
    early: with ``stop="component"`` as the solver plugins do by default (once the component of
    the 3 px dilated mask that holds the tip is frozen, `source_component`), with ``"mask"``
    once every mask pixel is (the whole mask: a map that reaches all the clutter)."""
    if stop not in STOPS:
        raise ValueError(f"stop must be one of {STOPS}, got {stop!r}")
    rect = Rectification.from_calibration(scene.calibration)
    image = rect.rectify_image(scene.left if view == "left" else scene.right, view)
    truth = scene.truth[view]
    centerline = rect.to_rect(np.asarray(truth["centerline_px"], np.float64), view)
    h, w = image.shape[:2]
    inside = (centerline >= 1).all(1) & (centerline[:, 0] <= w - 2) & (centerline[:, 1] <= h - 2)
    if not inside.all():
        raise OutOfFrame(f"{(~inside).sum()} of {len(centerline)} truth points outside the rectified {view} image")
    tip = centerline[0].copy()
    ctx = StageContext(stage="enhance", view=view, rng=np.random.default_rng(0), rectification=rect, image_shape=(h, w))
    params = FrangiParams(**{"polarity": "auto", **(filter_params or {})})
    out = Frangi(params).run({"image": image, "tip": tip}, ctx)
    stop_mask = out["mask"] if stop == "mask" else source_component(out["mask"], tip)
    time = arrival_time(1.0 / out["potential"], tip[None, :], scheme=scheme, stop_mask=stop_mask)
    valid = valid_region(rect, view, (h, w))
    return View(view, time, out["response"], out["mask"], tip, centerline[-1].copy(), centerline, (h, w), valid)


def scene_views(seed: int, scenario: str, size=(1280, 720), **options) -> list[View]:
    scene = generate_scene(seed, scenario, size=size)
    return [prepare_view(scene, view, **options) for view in ("left", "right")]


def distance_to_polyline(points: np.ndarray, polyline: np.ndarray) -> np.ndarray:
    """Each point's distance to the polyline's segments (vectorised in chunks)."""
    points = np.asarray(points, np.float64)
    a, b = polyline[:-1], polyline[1:]
    ab = b - a
    length2 = np.maximum((ab * ab).sum(1), 1e-12)
    out = np.empty(len(points))
    for start in range(0, len(points), 256):
        p = points[start : start + 256, None, :]
        t = np.clip(((p - a) * ab).sum(-1) / length2, 0.0, 1.0)
        out[start : start + 256] = np.hypot(*(a + t[..., None] * ab - p).transpose(2, 0, 1)).min(1)
    return out


def scores(trace, view: View) -> dict:
    """End error (px), 2D centreline error (truth points to the traced polyline: mean, max)."""
    d = distance_to_polyline(view.centerline, trace.centerline)
    return {
        "end_px": float(np.hypot(*(trace.end - view.end))),
        "turning_px": float(np.hypot(*(trace.turning_point - view.end))),
        "mean2d_px": float(d.mean()),
        "max2d_px": float(d.max()),
    }
