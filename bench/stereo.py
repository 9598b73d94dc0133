"""Stereo geometry benchmark: matchers x smoothing on exact and noisy centrelines.

    .venv/bin/python bench/stereo.py [--seeds 10] [--length-mm 100]

Threads: the truth of synthetic scenes (``--source synth``, suturekit.framework.synth, every
scenario; its rigs converge ~10 degrees and the threads bend tightly), or random smooth 3D
curves ~200 mm in front of the rig of tests/helpers/stereo_rig.py (``--source rig``: f ~ 2000
px, 60 mm baseline, toe-in, roll, distortion). The truth centrelines (ORIGINAL pixels) are
mapped to rectified pixels, resampled every pixel of their own arc in each view and fed to the
matchers with no image processing. Noise models, added to the rectified centrelines:
``exact``; ``iid`` Gaussian per coordinate; ``correlated`` Gaussian smoothed along the arc (like
a traced centreline's slow wobble). Prints, per configuration, the length error (mean |%| and
worst %), the mean shape error (mm, distance to the true curve) and the time per reconstruction.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
from scipy.ndimage import gaussian_filter1d
from scipy.spatial import cKDTree

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from helpers.stereo_rig import (
    curve_length,
    densify_for_pixels,
    make_calibration,
    project,
    random_thread,
    resample_by_arc,
)
from suturekit.framework.errors import ReconstructionError
from suturekit.framework.reconstruct import ReconstructParams, reconstruct
from suturekit.framework.stereo import Rectification
from suturekit.framework.synth import SCENARIOS, layout_scene
from suturekit.plugins.matchers.interpolated import match_interpolated
from suturekit.plugins.matchers.row_equal import match_row_equal


def every_px(points: np.ndarray) -> np.ndarray:
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(points, axis=0), axis=1))])
    t = np.linspace(0.0, s[-1], int(np.ceil(s[-1])) + 1)
    return np.column_stack([np.interp(t, s, points[:, k]) for k in range(2)])


def noisy(points: np.ndarray, model: str, sigma: float, rng: np.random.Generator) -> np.ndarray:
    if model == "exact":
        return points
    noise = rng.normal(0.0, sigma, points.shape)
    if model == "correlated":
        noise = gaussian_filter1d(noise, 3.0, axis=0, mode="nearest")
        noise *= sigma / max(noise.std(), 1e-12)
    return points + noise


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=10)
    ap.add_argument("--length-mm", type=float, default=100.0, help="thread length (rig threads only)")
    ap.add_argument("--source", choices=("synth", "rig"), default="synth",
                    help="synth: the truth of suturekit.framework.synth scenes (all scenarios); rig: tests/helpers/stereo_rig.py")
    args = ap.parse_args()
    def interpolated(**kwargs):
        def match(left, right):
            m = match_interpolated(left, right, **kwargs)
            return m.left, m.right
        return match

    matchers = {
        "row-equal(60)": lambda left, right: match_row_equal(left, right, keypoints=60),
        "interpolated(all)": interpolated(),
        "interpolated(60)": interpolated(keypoints=60),
    }
    recon = {
        "default(auto)": ReconstructParams(),
        "h=4": ReconstructParams(smoothing_px=4),
        "h=8": ReconstructParams(smoothing_px=8),
        "noise=0.3": ReconstructParams(noise_px=0.3),
        "interp-spline": ReconstructParams(smoothing=False),
        "polyline": ReconstructParams(polyline=True),
    }
    noise_models = [("exact", 0.0), ("iid", 0.2), ("correlated", 0.3)]
    scenes = []
    for seed in range(args.seeds):
        if args.source == "synth":
            layout = layout_scene(seed, SCENARIOS[seed % len(SCENARIOS)], (50.0, 80.0, 100.0)[seed % 3])
            truth = layout.truth()
            rect = Rectification.from_calibration(layout.rig.calibration())
            points, length = np.asarray(truth["points_mm"]), float(truth["length_mm"])
            px = {v: np.asarray(truth[v]["centerline_px"]) for v in ("left", "right")}
        else:
            calib = make_calibration()
            rect = Rectification.from_calibration(calib)
            points = random_thread(seed, length_mm=args.length_mm)
            length = curve_length(points)
            dense = densify_for_pixels(points, calib, 0.5)
            px = {v: project(calib, dense, v) for v in ("left", "right")}
        # Each view resampled on its own, every pixel of its arc, as a tracer delivers it.
        rl, rr = (every_px(rect.to_rect(px[v], v)) for v in ("left", "right"))
        scenes.append((length, cKDTree(resample_by_arc(points, 20 * len(points))), rl, rr, rect))
    print(f"{len(scenes)} {args.source} threads; noise added to the rectified centrelines")
    print(f"{'noise':<16} {'matcher':<18} {'curve':<14} {'|len err| %':>11} {'worst %':>8} {'shape mm':>9} {'ms':>6}")
    for model, sigma in noise_models:
        for mname, match in matchers.items():
            for rname, params in recon.items():
                errs, shapes, times, failed = [], [], [], 0
                for k, (length, tree, rl, rr, rect) in enumerate(scenes):
                    rng = np.random.default_rng(1000 + k)
                    left, right = noisy(rl, model, sigma, rng), noisy(rr, model, sigma, rng)
                    t0 = time.perf_counter()
                    try:
                        a, b = match(left, right)
                        pts, measured = reconstruct(a, b, rect, params)
                    except ReconstructionError:
                        failed += 1
                        continue
                    times.append(time.perf_counter() - t0)
                    errs.append(100.0 * (measured - length) / length)
                    shapes.append(tree.query(pts)[0].mean())
                errs = np.asarray(errs)
                worst = errs[np.argmax(np.abs(errs))] if len(errs) else np.nan
                label = f"{model}({sigma:g})" if sigma else model
                print(
                    f"{label:<16} {mname:<18} {rname:<14} {np.mean(np.abs(errs)):>11.3f} {worst:>+8.3f} "
                    f"{np.mean(shapes):>9.4f} {1000 * np.mean(times):>6.0f}" + (f"  ({failed} failed)" if failed else "")
                )


if __name__ == "__main__":
    main()
