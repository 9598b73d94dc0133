"""Time per stage and in total for one stereo pair, at 1280x720 and 1920x1080.

    .venv/bin/python bench/pipeline.py [--pipeline paper] [--pairs 5] [--oracle-tip] [--set STAGE.PARAM=VALUE]

Scenes come from the generator (fixed seeds), so the numbers are reproducible; the first run of
each size is a warm-up (rectification maps, model load) and is not counted. The scenes are
rendered in a child process; peak memory is this process's maximum resident set size at the end
(the pipeline's, models included). A per-view stage's time is its slower view's (as the runner
times it: the two views run on two threads, a view's time including any wait for the GIL that
the other view's Python holds), so the stages need not add up to ``total``, the run's wall
clock. ``cpu`` is the process's CPU time per pair (all threads, the two views together): the
work done, which time spent waiting does not count (on a virtual machine shared with other
jobs it still grows with their load, by up to 1.6x here).

Memory. Leave glibc's malloc at its defaults: it serves arrays above 128 KiB from fresh mappings
only until the first such array is freed, then raises that threshold (up to 32 MiB) so that later
ones reuse the heap. Setting ``MALLOC_TRIM_THRESHOLD_`` alone turns that adjustment off and
leaves the threshold at 128 KiB: every 1080p float image is then mapped afresh and its pages
faulted in on first touch, which on this VM costs about 3.7 ms per MB.
Measured on 2026-12-25 (`--pipeline best --pairs 6`, two rounds, the 1920x1080 total): defaults
380 / 385 ms; ``MALLOC_TRIM_THRESHOLD_=68719476736`` alone 547 / 515 ms; with
``MALLOC_MMAP_MAX_=0`` too 379 / 363 ms; ``MALLOC_ARENA_MAX=1 MALLOC_MMAP_MAX_=0
MALLOC_TRIM_THRESHOLD_=68719476736`` 406 / 327 ms (peak memory 546-800 MB across them).
"""
from __future__ import annotations

import argparse
import multiprocessing
import resource
import statistics
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

from suturekit.framework.api import prepare_pipeline
from suturekit.framework.errors import SuturekitError
from suturekit.framework.io import load_stereo, read_json
from suturekit.framework.runner import Runner
from suturekit.framework.synth import generate_scene, write_scene

SIZES = ((1280, 720), (1920, 1080))


def _render(seed: int, scenario: str, size: tuple[int, int], folder: Path) -> None:
    write_scene(generate_scene(seed, scenario, size=size), folder)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--pipeline", default="paper")
    ap.add_argument("--pairs", type=int, default=5)
    ap.add_argument("--oracle-tip", action="store_true", help="truth tips via the manual detector")
    ap.add_argument("--scenario", default="porcine")
    ap.add_argument("--set", action="append", default=[], metavar="STAGE.PARAM=VALUE",
                    help="override a parameter, as `suturekit run --set` does (repeatable)")
    args = ap.parse_args()
    try:
        prepare_pipeline(args.pipeline, overrides=args.set)  # bad input stops here, before rendering
    except SuturekitError as exc:
        ap.error(str(exc))
    with tempfile.TemporaryDirectory(prefix="suturekit-bench-") as scratch:  # the rendered scenes, removed after
        tmp = Path(scratch)
        print(f"pipeline {args.pipeline}{''.join(' --set ' + v for v in args.set)}, {args.pairs} pairs per size, scenario {args.scenario}")
        for size in SIZES:
            timings: dict[str, list[float]] = {}
            failures = 0
            folders = [tmp / f"{size[0]}x{size[1]}-{i}" for i in range(args.pairs + 1)]
            # rendered in a child process, so the peak memory below is the pipeline's, not the renderer's
            with ProcessPoolExecutor(max_workers=1, mp_context=multiprocessing.get_context("spawn")) as pool:
                list(pool.map(_render, [1000 + i for i in range(args.pairs + 1)], [args.scenario] * len(folders),
                              [size] * len(folders), folders))
            for i, folder in enumerate(folders):
                truth = read_json(folder / "truth.json")
                tips = {v: truth[v]["tip_px"] for v in ("left", "right")} if args.oracle_tip else None
                pipeline = prepare_pipeline(args.pipeline, overrides=args.set, tips=tips)
                left, right, calib = load_stereo(folder / "left.png", folder / "right.png", folder / "stereo.yml")
                try:
                    runner = Runner(pipeline)
                    cpu = time.process_time()
                    result = runner.run(left, right, calib).result
                    cpu = time.process_time() - cpu
                except SuturekitError as exc:
                    failures += 1
                    print(f"  {folder.name}: {exc}", file=sys.stderr)
                    continue
                if i == 0:
                    continue  # warm-up
                for stage, t in result["timings_s"].items():
                    timings.setdefault(stage, []).append(t)
                timings.setdefault("cpu", []).append(cpu)
            print(f"\n{size[0]}x{size[1]}  (median over {len(timings.get('total', []))} pairs, {failures} failed)")
            for stage, values in timings.items():
                print(f"  {stage:<12} {1000 * statistics.median(values):8.1f} ms")
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"\npeak memory (max RSS) {peak_mb:.0f} MB")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
