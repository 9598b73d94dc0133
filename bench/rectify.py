"""Rectifying a stereo pair whose calibration is new: the two views' maps built at once.

    .venv/bin/python bench/rectify.py [--size 1920x1080] [--rounds 20]

What the runner's rectify stage does for a pair from a rig it has not seen (the bench's synthetic
scenes each have one; a program's first pair): the rectification computed, then both views
rectified on two threads (`Runner._map`, OpenCV on one thread each), each view building its
remap tables first. Timed as it is (a lock per view, so the two views' maps are built at once)
and with the views' map builds behind one shared lock (how it was before 2026-12-25: the second
view waited for the first's tables), the two interleaved round by round in one process; min and
median per pair.
"""
from __future__ import annotations

import argparse
import statistics
import tempfile
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

from suturekit.framework import stereo
from suturekit.framework.io import load_stereo
from suturekit.framework.runner import _opencv_threads
from suturekit.framework.synth import generate_scene, write_scene


def one_lock(maps):
    """``Rectification.maps`` with every view's build behind one lock."""
    shared = threading.Lock()

    def locked(self, view):
        with shared:
            return maps(self, view)

    return locked


def rectify_pair(left, right, calib, pool: ThreadPoolExecutor) -> float:
    stereo.clear_cache()
    t0 = time.perf_counter()
    rect = stereo.Rectification.from_calibration(calib, alpha=0.0)
    with _opencv_threads(1):
        list(pool.map(rect.rectify_image, (left, right), ("left", "right")))
    return time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", default="1920x1080")
    ap.add_argument("--rounds", type=int, default=20)
    args = ap.parse_args()
    size = tuple(int(v) for v in args.size.lower().split("x"))
    with tempfile.TemporaryDirectory(prefix="suturekit-bench-") as tmp:
        write_scene(generate_scene(1000, "porcine", size=size), Path(tmp))
        left, right, calib = load_stereo(Path(tmp) / "left.png", Path(tmp) / "right.png", Path(tmp) / "stereo.yml")
    per_view = stereo.Rectification.maps
    variants = {"a lock per view (as shipped)": per_view, "one lock for both views": one_lock(per_view)}
    times: dict[str, list[float]] = {name: [] for name in variants}
    with ThreadPoolExecutor(2) as pool:
        rectify_pair(left, right, calib, pool)  # warm-up
        try:
            for _ in range(args.rounds):
                for name, maps in variants.items():
                    stereo.Rectification.maps = maps
                    times[name].append(rectify_pair(left, right, calib, pool))
        finally:
            stereo.Rectification.maps = per_view
    print(f"rectifying a {size[0]}x{size[1]} pair with a new calibration, {args.rounds} rounds interleaved")
    for name, values in times.items():
        print(f"  {name:<30} min {1e3 * min(values):6.1f} ms   median {1e3 * statistics.median(values):6.1f} ms")


if __name__ == "__main__":
    main()
