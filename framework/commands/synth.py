"""``suturekit synth``: render synthetic stereo suture scenes with exact ground truth.

    suturekit synth --out DIR --count N --seed S [--scenario NAME ...] [--length-mm L ...] [--size WxH]

Writes ``DIR/NNNN-<scenario>/`` folders (left.png, right.png, stereo.yml, truth.json).
The same arguments give the same bytes.
"""
from __future__ import annotations

import argparse
import os
import re
import sys

from ..errors import UsageError

DEFAULT_SIZE = "1280x720"


def parse_size(text: str) -> tuple[int, int]:
    """``"1280x720"`` -> ``(1280, 720)``; anything else is a one-line `UsageError`."""
    match = re.fullmatch(r"\s*(\d+)\s*[xX]\s*(\d+)\s*", str(text))
    if not match:
        raise UsageError(f"--size: expected WIDTHxHEIGHT such as 1280x720 (got '{text}')")
    width, height = int(match.group(1)), int(match.group(2))
    if not (64 <= width <= 8192 and 64 <= height <= 8192):
        raise UsageError(f"--size: {width}x{height} is out of range (64 to 8192 px a side)")
    return width, height


def add_parser(subparsers) -> argparse.ArgumentParser:
    """Add the ``synth`` subcommand to an ``argparse`` subparsers object."""
    from ..synth import SCENARIOS

    parser = subparsers.add_parser(
        "synth", help="render synthetic stereo suture scenes with exact ground truth",
        description="Render synthetic stereo suture scenes (left.png, right.png, stereo.yml, truth.json "
                    "per scene folder). Scenarios: " + ", ".join(SCENARIOS) + ".")
    parser.add_argument("--out", required=True, help="folder to write the scene folders into")
    parser.add_argument("--count", type=int, default=1, help="number of scenes (default 1)")
    parser.add_argument("--seed", type=int, default=0, help="data set seed (default 0)")
    parser.add_argument("--scenario", nargs="+", metavar="NAME", default=None,
                        help="scenarios to cycle through (default: all)")
    parser.add_argument("--length-mm", nargs="+", type=float, metavar="L", default=None,
                        help="thread lengths to cycle through (default: drawn from 50, 80, 100)")
    parser.add_argument("--size", default=DEFAULT_SIZE, help=f"image size WxH (default {DEFAULT_SIZE})")
    parser.add_argument("--workers", type=int, default=None, metavar="N",
                        help="processes rendering in parallel (default: the CPU count); the output is the same")
    parser.set_defaults(func=main)
    return parser


def main(args: argparse.Namespace) -> int:
    from ..synth import SCENARIOS, generate_dataset

    size = parse_size(args.size)
    scenarios = list(args.scenario) if args.scenario else list(SCENARIOS)
    unknown = [name for name in scenarios if name not in SCENARIOS]
    if unknown:
        raise UsageError(f"--scenario: unknown scenario '{unknown[0]}' (scenarios: {', '.join(SCENARIOS)})")
    if args.count < 1:
        raise UsageError(f"--count: must be at least 1 (got {args.count})")
    if args.seed < 0:
        raise UsageError(f"--seed: must be a non-negative integer (got {args.seed})")
    lengths = list(args.length_mm) if args.length_mm else None
    for length in lengths or []:
        if not (5.0 <= length <= 400.0):
            raise UsageError(f"--length-mm: must be between 5 and 400 mm (got {length:g})")
    workers = args.workers if args.workers is not None else (os.cpu_count() or 1)
    if workers < 1:
        raise UsageError(f"--workers {workers}: must be at least 1")
    folders = generate_dataset(args.out, args.count, args.seed, scenarios, lengths, size, progress=args.count > 1,
                               workers=workers)
    print(f"wrote {len(folders)} scene{'s' if len(folders) != 1 else ''} to {args.out} "
          f"({size[0]}x{size[1]}, seed {args.seed})", file=sys.stdout)
    return 0
