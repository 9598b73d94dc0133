"""Synthetic scenes for the tracers: rectified views with the filter, potential and solver run on
them, and the paper's scores (Tables III-IV). Used by tests/plugins/tracers/test_accuracy.py and
bench/tracers.py."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from suturekit.framework.imageops import auto_polarity, to_gray
from suturekit.framework.potential import potential_image
from suturekit.framework.stereo import Rectification
from suturekit.framework.synth import generate_scene
from suturekit.plugins.filters import frangi
from suturekit.plugins.solvers import arrival_time
from suturekit.plugins.tracers._common import valid_region

#: The settings the tracers are measured with (the paper's filter, the ridge potential, MFMM).
SIGMAS = (1.0, 2.0, 3.0, 4.0)
THRESHOLD = 0.05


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


def prepare_view(scene, view: str, *, sigmas=SIGMAS, threshold=THRESHOLD, potential="ridge", scheme="mfmm",
                 potential_params: dict | None = None) -> View:
    rect = Rectification.from_calibration(scene.calibration)
    image = rect.rectify_image(scene.left if view == "left" else scene.right, view)
    truth = scene.truth[view]
    centerline = rect.to_rect(np.asarray(truth["centerline_px"], np.float64), view)
    h, w = image.shape[:2]
    inside = (centerline >= 1).all(1) & (centerline[:, 0] <= w - 2) & (centerline[:, 1] <= h - 2)
    if not inside.all():
        raise OutOfFrame(f"{(~inside).sum()} of {len(centerline)} truth points outside the rectified {view} image")
    tip = centerline[0].copy()
    gray = to_gray(image)
    response = frangi(gray, sigmas, polarity=auto_polarity(gray, tip))
    mask = response > threshold
    speed = 1.0 / potential_image(response, form=potential, **(potential_params or {}))
    time = arrival_time(speed, tip[None, :], scheme=scheme, stop_mask=mask)
    valid = valid_region(rect, view, gray.shape)
    return View(view, time, response, mask, tip, centerline[-1].copy(), centerline, gray.shape, valid)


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
