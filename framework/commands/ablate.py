"""``suturekit ablate``: compare plugin combinations on a scene set."""
from __future__ import annotations

import argparse
import os
from pathlib import Path

from ..errors import UsageError


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "ablate", help="compare plugin combinations on a scene set",
        description="Run every variant of an ablation file (base, product, exclude, named variants) on every scene, "
        "cached per (variant, scene) so an interrupted run resumes; write report.md, report.csv and box plots.",
    )
    p.add_argument("file", metavar="FILE.toml", help="the ablation file")
    p.add_argument("--data", required=True, metavar="DIR", help="a folder of scenes")
    p.add_argument("--executor", choices=("local", "dask"), default="local", help="local processes (default) or Dask distributed")
    p.add_argument("--workers", type=int, default=None, metavar="N", help="worker processes (default: the CPU count, at most 4)")
    p.add_argument("--scheduler", metavar="ADDRESS", help="a running Dask scheduler, e.g. tcp://host:8786 (implies --executor dask)")
    p.add_argument("--out", default="ablation-out", metavar="DIR", help="report and cache folder (default: ./ablation-out)")
    p.add_argument("--oracle-tip", action="store_true", help="feed the truth tips to the manual detector (also: oracle_tip = true in the file)")
    p.add_argument("--rerun-scene", metavar="SCENE", help="also record every variant on this scene side by side (ablation.rrd)")
    p.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    from ..ablation import load_ablation
    from ..ablation_run import record_side_by_side, run_ablation
    from ..evaluate import find_scenes
    from ..report import write_ablation_report

    if args.workers is not None and args.workers < 1:
        raise UsageError(f"--workers {args.workers}: must be at least 1")
    ablation = load_ablation(args.file)  # every variant validated before any scene runs
    if args.oracle_tip:
        ablation.oracle_tip = True
    scenes = find_scenes(args.data)
    executor = "dask" if args.scheduler else args.executor
    workers = args.workers or min(4, os.cpu_count() or 1)
    out = Path(args.out)
    rows = run_ablation(ablation, scenes, out, executor=executor, workers=workers, scheduler=args.scheduler, progress=True)
    ranking = write_ablation_report(out, ablation, rows)
    print(ranking)
    print(f"{len(ablation.variants)} variants x {len(scenes)} scenes; report {out / 'report.md'}")
    if args.rerun_scene:
        matches = [s for s in scenes if s.name == args.rerun_scene]
        if not matches:
            raise UsageError(f"--rerun-scene {args.rerun_scene}: no such scene in {args.data}")
        path = record_side_by_side(ablation, matches[0], out / "ablation.rrd")
        print(f"recording of every variant on {matches[0].name}: {path}")
    return 0
