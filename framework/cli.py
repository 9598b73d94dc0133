"""The ``suturekit`` command line (see the contract in docs and ``suturekit COMMAND --help``).

Exit status: 0 done; 2 bad usage, configuration or input (nothing computed); 1 the input was valid
but no thread could be reconstructed (or an internal error). Every failure is one line on stderr.
"""
from __future__ import annotations

import argparse
import importlib
import logging
import sys
import traceback

from .errors import SuturekitError, UsageError

#: subcommand modules under suturekit.framework.commands; each has add_parser(subparsers)
COMMANDS = ("run", "check", "plugins", "view", "synth", "eval", "calibrate", "train", "ablate")


class _Parser(argparse.ArgumentParser):
    """argparse that raises instead of exiting, so usage errors follow the one-line rule."""

    def error(self, message: str) -> None:  # type: ignore[override]
        raise UsageError(f"{self.prog}: {message}")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="suturekit",
        description="Find a suture thread in a calibrated stereo pair and reconstruct it in 3D.",
    )
    from suturekit import __version__

    parser.add_argument("--version", action="version", version=f"suturekit {__version__}")
    parser.add_argument("-v", "--verbose", action="store_true", help="debug logs and tracebacks")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    for name in COMMANDS:
        try:
            module = importlib.import_module(f"suturekit.framework.commands.{name}")
        except ModuleNotFoundError as exc:
            if exc.name == f"suturekit.framework.commands.{name}":
                continue  # that command is not part of this build yet
            raise
        module.add_parser(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    verbose = "-v" in argv or "--verbose" in argv
    logging.basicConfig(level=logging.DEBUG if verbose else logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    try:
        parser = build_parser()
        args = parser.parse_args(argv)
        if not getattr(args, "func", None):
            parser.print_help(sys.stderr)
            return 2
        return int(args.func(args) or 0)
    except SuturekitError as exc:
        if verbose:
            traceback.print_exc()
        print(f"suturekit: {exc}", file=sys.stderr)
        return exc.exit_status
    except BrokenPipeError:  # e.g. `suturekit plugins | head`: the reader left, nothing to say
        sys.stderr.close()
        return 0
    except KeyboardInterrupt:
        print("suturekit: interrupted", file=sys.stderr)
        return 130
    except Exception as exc:  # a bug: still one line, the traceback with -v
        if verbose:
            traceback.print_exc()
        first = f"{type(exc).__name__}: {exc}".splitlines()[0]
        print(f"suturekit: internal error: {first} (run with -v for the traceback)", file=sys.stderr)
        return 1


if __name__ == "__main__":
    raise SystemExit(main())
