"""``suturekit eval``: run a pipeline over a scene set and score it the way the paper does."""
from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from ..api import prepare_pipeline
from ..evaluate import detection_summary, evaluate, find_scenes
from ..io import write_json_atomic


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "eval", help="score a pipeline on synthetic scenes",
        description="Run a pipeline over scene folders (left.png, right.png, stereo.yml, truth.json) and score tip, end, "
        "2D centreline, 3D length and shape errors and the success rate, per scenario and overall.",
    )
    p.add_argument("--data", required=True, metavar="DIR", help="a folder of scenes (as `suturekit synth` writes)")
    p.add_argument("--pipeline", default="paper", metavar="P", help="a built-in pipeline's name or a TOML file (default: paper)")
    p.add_argument("--oracle-tip", action="store_true", help="feed the truth tips to the manual detector")
    p.add_argument("--set", metavar="STAGE.PARAM=VALUE", action="append", default=[], dest="overrides", help="override a parameter")
    p.add_argument("--out", default="eval-out", metavar="DIR", help="where eval.json, eval.md and the plots go (default: ./eval-out)")
    p.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    from ..report import write_eval_report
    from ..scoring import summarize

    scenes = find_scenes(args.data)
    base = prepare_pipeline(args.pipeline, overrides=args.overrides)  # validate once, before any scene runs

    def make_pipeline(truth: dict[str, Any]):
        if not args.oracle_tip:
            return base
        tips = {v: truth[v]["tip_px"] for v in ("left", "right")}
        return prepare_pipeline(args.pipeline, overrides=args.overrides, tips=tips)

    rows = evaluate(scenes, make_pipeline, progress=True)
    summary = summarize(rows)
    detection = detection_summary(rows)
    if detection is not None:
        summary["detection"] = detection
    out = Path(args.out)
    payload = {"pipeline": base.name, "config": base.config(), "oracle_tip": args.oracle_tip, "data": str(args.data), "summary": summary, "rows": rows}
    write_json_atomic(out / "eval.json", payload)
    table = write_eval_report(out, rows, summary, title=f"{base.name} on {args.data}" + (" (oracle tip)" if args.oracle_tip else ""))
    print(table)
    overall = summary["overall"]
    print(f"{len(rows)} scenes, success {100 * overall['success_rate']:.1f} %; report {out / 'eval.md'}")
    return 0
