"""``suturekit view``: open the Rerun viewer on a run folder or an .rrd file."""
from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
from pathlib import Path

from ..errors import UsageError


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("view", help="open a run's recording in the Rerun viewer", description="Open the Rerun viewer on a run folder (its run.rrd) or an .rrd file.")
    p.add_argument("path", metavar="PATH", help="a run folder or an .rrd file")
    p.add_argument("--web", action="store_true", help="serve the web viewer instead of a native window")
    p.set_defaults(func=main)


def recording_path(path: str) -> Path:
    p = Path(path)
    if p.is_dir():
        rrds = sorted(p.glob("*.rrd"))
        if not rrds:
            raise UsageError(f"{p}: no .rrd recording in this folder (was the run made with --no-rerun?)")
        return p / "run.rrd" if (p / "run.rrd").exists() else rrds[0]
    if not p.is_file():
        raise UsageError(f"{p}: no such run folder or recording")
    if p.suffix != ".rrd":
        raise UsageError(f"{p}: not a Rerun recording (.rrd)")
    return p


def viewer_command(rrd: Path, web: bool) -> list[str]:
    exe = shutil.which("rerun")
    base = [exe] if exe else [sys.executable, "-m", "rerun"]
    return base + (["--web-viewer", str(rrd)] if web else [str(rrd)])


def main(args: argparse.Namespace) -> int:
    rrd = recording_path(args.path)
    cmd = viewer_command(rrd, args.web)
    if not args.web and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY") or sys.platform in ("darwin", "win32")):
        raise UsageError(f"{rrd}: no display to open the viewer on; use --web, or copy the file and run: rerun {rrd.name}")
    return subprocess.call(cmd)
