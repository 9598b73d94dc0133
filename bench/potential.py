"""Benchmark: how well each potential (eq. 9-10) keeps a fast-marching front on the thread.

    .venv/bin/python bench/potential.py [--seeds 4] [--size 640x360]

For each synthetic scene (`suturekit.framework.synth`, every scenario, left view): Frangi with
the paper's constants and the polarity read off the true thread, then scikit-fmm's travel time
from the true tip over each candidate potential. Score: the area (pixels) the front has swept
when it reaches the thread's true far end, per centreline pixel; about the thread's width is
ideal, large values mean the front leaked into the background. Prints, per variant, the median,
the geometric mean and the worst score, the dynamic range max P / min P for T in [0, 1], and how
many pixels scikit-fmm left non-finite. Slow (minutes): it is a study, not a test.
"""

from __future__ import annotations

import argparse
import warnings

import cv2
import numpy as np
import skfmm
from suturekit.framework.imageops import to_gray
from suturekit.framework.potential import potential_image
from suturekit.framework.synth import SCENARIOS, generate_scene
from suturekit.plugins.filters import frangi

VARIANTS = {  # name: (form, s, xi, w)
    "ridge defaults": ("ridge", 10.0, 0.1, 0.1),
    "ridge w=1e-2": ("ridge", 10.0, 0.1, 1e-2),
    "ridge w=1e-3": ("ridge", 10.0, 0.1, 1e-3),
    "ridge s=1 w=1e-3": ("ridge", 1.0, 0.1, 1e-3),
    "ridge s=30 xi=.3": ("ridge", 30.0, 0.3, 1.23e-3),
    "boundary s=10 w=1e-3": ("boundary", 10.0, 0.1, 1e-3),
    "boundary s=10 w=0.1": ("boundary", 10.0, 0.1, 0.1),
}


def scene_cases(seeds: int, size: tuple[int, int]):
    for scenario in SCENARIOS:
        for seed in range(1, seeds + 1):
            scene = generate_scene(seed=seed, scenario=scenario, size=size)
            gray = to_gray(scene.left)
            centreline = np.asarray(scene.truth["left"]["centerline_px"])
            xs = np.clip(np.round(centreline[:, 0]).astype(int), 0, gray.shape[1] - 1)
            ys = np.clip(np.round(centreline[:, 1]).astype(int), 0, gray.shape[0] - 1)
            on = np.zeros(gray.shape, np.uint8)
            on[ys, xs] = 1
            outer = cv2.dilate(on, np.ones((15, 15), np.uint8))
            ring = outer > cv2.dilate(on, np.ones((7, 7), np.uint8))
            darker = np.median(gray[ys, xs]) < np.median(gray[ring])
            response = frangi(gray, polarity="dark" if darker else "bright")
            yield scenario, response, xs, ys


def swept_area(potential: np.ndarray, xs: np.ndarray, ys: np.ndarray) -> tuple[float, int]:
    phi = np.ones(potential.shape)
    phi[ys[0], xs[0]] = -1.0
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        time = np.asarray(skfmm.travel_time(phi, 1.0 / potential))
    bad = int((~np.isfinite(time)).sum())
    time = np.where(np.isfinite(time), time, np.inf)
    return float((time <= time[ys[-1], xs[-1]]).sum()) / len(xs), bad


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=4)
    parser.add_argument("--size", default="640x360")
    args = parser.parse_args()
    size = tuple(int(v) for v in args.size.split("x"))
    cases = list(scene_cases(args.seeds, size))
    print(f"{len(cases)} scenes, {size[0]}x{size[1]}")
    print(f"{'variant':<22} {'range':>9} {'median':>8} {'geomean':>8} {'worst':>8} {'NaN px':>7}")
    for name, (form, s, xi, w) in VARIANTS.items():
        scores, bad = [], 0
        for _, response, xs, ys in cases:
            score, nonfinite = swept_area(potential_image(response, form, s, xi, w), xs, ys)
            scores.append(score)
            bad += nonfinite
        ends = potential_image(np.array([[0.0, 1.0]]), "ridge", s, xi, w)[0]
        v = np.maximum(np.array(scores), 1e-9)
        print(
            f"{name:<22} {ends[0] / ends[1]:>9.2g} {np.median(v):>8.2f} "
            f"{np.exp(np.mean(np.log(v))):>8.2f} {v.max():>8.1f} {bad:>7}"
        )


if __name__ == "__main__":
    main()
