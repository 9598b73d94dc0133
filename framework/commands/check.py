"""``suturekit check``: validate a pipeline file without computing anything."""
from __future__ import annotations

import argparse
import sys

from ..errors import ConfigError
from ..pipeline import load_pipeline


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("check", help="validate a pipeline without computing", description="Validate a pipeline TOML file (or a built-in name): plugins, params, wiring, cycles.")
    p.add_argument("file", metavar="FILE", help="a pipeline TOML file or a built-in pipeline's name")
    p.add_argument("--set", metavar="STAGE.PARAM=VALUE", action="append", default=[], dest="overrides", help="override a parameter (repeatable)")
    p.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    try:
        pipeline = load_pipeline(args.file, args.overrides)
    except ConfigError as exc:
        for err in exc.errors:  # one line per problem, every problem at once
            print(f"suturekit: {exc.source}: {err}" if exc.source else f"suturekit: {err}", file=sys.stderr)
        return 2
    chain = " -> ".join(f"{n} ({pipeline.stages[n].plugin.name})" for n in pipeline.order)
    print(f"ok: {pipeline.name}: {chain}")
    return 0
