"""``suturekit run``: one stereo pair through a pipeline."""
from __future__ import annotations

import argparse
import json
from pathlib import Path

from ..api import parse_point, run_pipeline, sample_pair
from ..errors import ReconstructionError, UsageError


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "run",
        help="reconstruct the thread in one stereo pair",
        description="Run a pipeline on a stereo pair; with no inputs, the default pipeline on the bundled sample pair.",
    )
    p.add_argument("--left", metavar="L", help="left image (as the calibration names it)")
    p.add_argument("--right", metavar="R", help="right image")
    p.add_argument("--calib", metavar="C", help="stereo calibration file (.yml/.yaml/.json/.xml)")
    p.add_argument("--pipeline", metavar="P", default="paper", help="a built-in pipeline's name or a TOML file (default: paper)")
    p.add_argument("--tip-left", metavar="X,Y", help="the thread's free end in the original left image (selects the manual detector)")
    p.add_argument("--tip-right", metavar="X,Y", help="the free end in the original right image")
    p.add_argument("--set", metavar="STAGE.PARAM=VALUE", action="append", default=[], dest="overrides", help="override a parameter (repeatable)")
    p.add_argument("--out", metavar="DIR", default="out", help="where result.json and run.rrd go (default: ./out)")
    p.add_argument("--no-rerun", action="store_true", help="do not write the Rerun recording")
    p.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    tips = None
    if bool(args.tip_left) != bool(args.tip_right):
        raise UsageError("--tip-left and --tip-right go together")
    if args.tip_left:
        tips = {"left": parse_point(args.tip_left, "--tip-left"), "right": parse_point(args.tip_right, "--tip-right")}
    from ..recording import rerun_enabled_by_env

    rerun = not args.no_rerun and rerun_enabled_by_env()
    out = Path(args.out)
    try:
        output = run_pipeline(
            args.pipeline, args.left, args.right, args.calib, tips=tips, overrides=args.overrides, out=out, rerun=rerun
        )
    except ReconstructionError as exc:
        rrd = out / "run.rrd"
        if rerun and rrd.exists():
            raise ReconstructionError(f"{exc} (recording so far: {rrd})") from None
        raise
    result = output.result
    line = f"length {result['length_mm']:.2f} mm"
    if (args.left, args.right, args.calib) == (None, None, None):
        truth_path = sample_pair()["truth"]
        if truth_path.is_file():
            truth = json.loads(truth_path.read_text())["length_mm"]
            err = result["length_mm"] - truth
            line += f" (truth {truth:.2f} mm, error {err:+.2f} mm = {100 * err / truth:+.2f} %)"
    line += f"; {result['pipeline']} in {result['timings_s']['total']:.2f} s; result {out / 'result.json'}"
    if rerun:
        line += f"; recording {out / 'run.rrd'} (open: suturekit view {out})"
    print(line)
    return 0
