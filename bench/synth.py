"""Benchmark: synthetic scenes per second (render + write), at 1280x720 and 1920x1080.

    python bench/synth.py [--count N] [--scenario NAME ...]

Prints a table: size, scenes, seconds per scene (wall and CPU), scenes per second, and the share
spent writing the files. Scenarios cycle as in `suturekit synth`.
"""
from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

from suturekit.framework.synth import SCENARIOS, generate_scene, scene_seed, write_scene


def bench(size: tuple[int, int], count: int, scenarios: list[str], folder: Path) -> dict:
    generate_scene(0, scenarios[0], size=(320, 180))  # imports and first-call setup
    render = write = 0.0
    cpu0 = time.process_time()
    for i in range(count):
        t0 = time.perf_counter()
        scene = generate_scene(scene_seed(0, i), scenarios[i % len(scenarios)], size=size)
        t1 = time.perf_counter()
        write_scene(scene, folder / f"{i:04d}")
        t2 = time.perf_counter()
        render += t1 - t0
        write += t2 - t1
    cpu = time.process_time() - cpu0
    total = render + write
    return {"size": f"{size[0]}x{size[1]}", "scenes": count, "wall_s": total / count, "cpu_s": cpu / count,
            "per_s": count / total, "write_share": write / total}


def throughput(size: tuple[int, int], count: int, scenarios: list[str], folder: Path, workers: int) -> dict:
    """What `suturekit synth` delivers: scenes per second of wall time with ``workers`` processes."""
    from suturekit.framework.synth import generate_dataset

    t0 = time.perf_counter()
    generate_dataset(folder, count, 0, scenarios, size=size, workers=workers)
    wall = time.perf_counter() - t0
    return {"size": f"{size[0]}x{size[1]}", "scenes": count, "workers": workers, "per_s": count / wall}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--count", type=int, default=14)
    parser.add_argument("--scenario", nargs="+", default=list(SCENARIOS))
    parser.add_argument("--workers", type=int, default=os.cpu_count() or 1, help="processes for the throughput rows")
    args = parser.parse_args()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for size in ((1280, 720), (1920, 1080)):
            rows.append(bench(size, args.count, args.scenario, Path(tmp) / f"{size[0]}"))
    print(f"{'size':>10} {'scenes':>6} {'s/scene':>8} {'cpu s':>6} {'scenes/s':>9} {'writing':>8}")
    for r in rows:
        print(f"{r['size']:>10} {r['scenes']:>6} {r['wall_s']:>8.3f} {r['cpu_s']:>6.3f} {r['per_s']:>9.2f} {r['write_share']:>8.0%}")
    print(f"\nthroughput of `suturekit synth` (generate_dataset) with {args.workers} worker processes, start-up included:")
    with tempfile.TemporaryDirectory() as tmp:
        for size in ((1280, 720), (1920, 1080)):
            r = throughput(size, args.count, args.scenario, Path(tmp) / f"t{size[0]}", args.workers)
            print(f"{r['size']:>10} {r['scenes']:>6} scenes  {r['per_s']:.2f} scenes/s")


if __name__ == "__main__":
    main()
