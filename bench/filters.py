"""Benchmark: our Frangi and Sato against scikit-image's, on a 1080x1920 image.

    .venv/bin/python bench/filters.py [--repeats 5] [--threads N]

Same process, same grey float image (a synthetic scene: a dark curved thread over smooth shading,
texture and noise), sigmas (1, 2, 3, 4). Prints the median wall time of each and the ratio
ours / skimage (the target is <= 0.1). ``--threads`` sets OpenCV's thread count (default: its own).
"""

from __future__ import annotations

import argparse
import statistics
import time

import cv2
import numpy as np
import skimage.filters
from suturekit.plugins.filters import frangi, sato

SIGMAS = (1.0, 2.0, 3.0, 4.0)
SHAPE = (1080, 1920)


def scene(shape: tuple[int, int] = SHAPE, seed: int = 0) -> np.ndarray:
    """A float32 grey image in [0, 1]: shading, texture, noise and a dark sinuous thread."""
    rng = np.random.default_rng(seed)
    height, width = shape
    yy, xx = np.mgrid[0:height, 0:width].astype(np.float32)
    image = 0.6 + 0.2 * np.sin(xx / 300.0) * np.cos(yy / 200.0)
    texture = cv2.GaussianBlur(rng.standard_normal(shape).astype(np.float32), (0, 0), 3.0)
    image += 0.05 * texture / texture.std()
    xs = np.arange(100, width - 100)
    ys = (height / 2 + 250 * np.sin(xs / 250.0)).astype(np.int32)
    canvas = np.zeros(shape, np.uint8)
    cv2.polylines(
        canvas,
        [np.stack([xs, ys], 1).astype(np.int32)],
        False,
        255,
        thickness=4,
        lineType=cv2.LINE_AA,
    )
    image -= 0.3 * canvas.astype(np.float32) / 255.0
    image += rng.normal(0, 0.02, shape).astype(np.float32)
    return np.clip(image, 0, 1).astype(np.float32)


def median_time(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--skimage-repeats", type=int, default=3)
    parser.add_argument("--threads", type=int, default=None)
    args = parser.parse_args()
    if args.threads is not None:
        cv2.setNumThreads(args.threads)

    gray = scene()
    gray64 = gray.astype(np.float64)
    gray255 = gray64 * 255.0
    cases = [
        (
            "frangi",
            lambda: frangi(gray, SIGMAS, beta=0.5, c=15.0, gamma=2.0),
            lambda: skimage.filters.frangi(gray255, SIGMAS, beta=0.5, gamma=15.0),
        ),
        (
            "sato",
            lambda: sato(gray, SIGMAS),
            lambda: skimage.filters.sato(gray64, SIGMAS),
        ),
    ]
    threads = cv2.getNumThreads()
    print(f"image {SHAPE[0]}x{SHAPE[1]} float32, sigmas {SIGMAS}, OpenCV threads {threads}")
    print(f"{'filter':<8} {'ours (s)':>10} {'skimage (s)':>12} {'ratio':>8}")
    for name, ours, theirs in cases:
        ours()  # warm up (first-call allocations, OpenCV's thread pool)
        t_ours = median_time(ours, args.repeats)
        t_theirs = median_time(theirs, args.skimage_repeats)
        print(f"{name:<8} {t_ours:>10.4f} {t_theirs:>12.4f} {t_ours / t_theirs:>8.3f}")


if __name__ == "__main__":
    main()
