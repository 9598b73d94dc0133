"""Stereo geometry benchmark: matchers x smoothing on exact and noisy centrelines.

    .venv/bin/python bench/stereo.py [--seeds 10] [--length-mm 100]

Threads are random smooth 3D curves ~200 mm in front of a realistic rig (f ~ 2000 px, 60 mm
baseline, toe-in, roll, distortion; tests/helpers/stereo_rig.py), projected with
cv2.projectPoints into both ORIGINAL images at ~1 px spacing, mapped to rectified pixels and fed
to the matchers with no image processing. Noise models, added to the rectified centrelines:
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
from suturekit.plugins.matchers.interpolated import match_interpolated
from suturekit.plugins.matchers.row_equal import match_row_equal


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
    ap.add_argument("--length-mm", type=float, default=100.0)
    args = ap.parse_args()
    calib = make_calibration()
    rect = Rectification.from_calibration(calib)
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
        "default(h=8)": ReconstructParams(),
        "h=4": ReconstructParams(smoothing_px=4),
        "h=12": ReconstructParams(smoothing_px=12),
        "noise=0.3": ReconstructParams(noise_px=0.3),
        "interp-spline": ReconstructParams(smoothing=False),
        "polyline": ReconstructParams(polyline=True),
    }
    noise_models = [("exact", 0.0), ("iid", 0.2), ("correlated", 0.3)]
    scenes = []
    for seed in range(args.seeds):
        truth = random_thread(seed, length_mm=args.length_mm)
        dense = densify_for_pixels(truth, calib, 1.0)
        rl = rect.to_rect(project(calib, dense, "left"), "left")
        rr = rect.to_rect(project(calib, dense, "right"), "right")
        scenes.append((curve_length(truth), cKDTree(resample_by_arc(truth, 100001)), rl, rr))
    print(f"{len(scenes)} threads of {args.length_mm:g} mm at ~200 mm; rig f={rect.focal_px:.0f} px (rectified), b={rect.baseline_mm:.1f} mm")
    print(f"{'noise':<16} {'matcher':<18} {'curve':<14} {'|len err| %':>11} {'worst %':>8} {'shape mm':>9} {'ms':>6}")
    for model, sigma in noise_models:
        for mname, match in matchers.items():
            for rname, params in recon.items():
                errs, shapes, times, failed = [], [], [], 0
                for k, (length, tree, rl, rr) in enumerate(scenes):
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
