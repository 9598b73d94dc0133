"""Errors that reach a user as one line and an exit status.

`UsageError` (exit 2): bad usage, configuration or input; nothing is computed.
`ReconstructionError` (exit 1): the input was valid but no thread could be reconstructed.
Both carry a message that names what is wrong and where (file, TOML key, stage).
"""
from __future__ import annotations


class SuturekitError(Exception):
    """Base of every error the command line turns into one line on stderr.

    ``detected_tips_px``: when a run fails after its detector stage, the tips that stage chose
    (``{"left": [x, y], "right": [x, y]}``, original pixels), so that detection can be scored
    without a result.json; None when the run failed before (or in) the detector.
    """

    exit_status = 1
    detected_tips_px: dict[str, list[float]] | None = None


class UsageError(SuturekitError, ValueError):
    """Bad command line, configuration or input file (exit status 2)."""

    exit_status = 2


class ConfigError(UsageError):
    """A pipeline file is invalid; ``errors`` holds every problem found, one line each."""

    def __init__(self, errors: list[str], source: str = "") -> None:
        self.errors = list(errors)
        self.source = source
        head = f"{source}: " if source else ""
        if len(self.errors) == 1:
            super().__init__(head + self.errors[0])
        else:
            super().__init__(head + f"{len(self.errors)} errors: " + "; ".join(self.errors))


class ReconstructionError(SuturekitError):
    """Valid input, but a stage could not find or reconstruct the thread (exit status 1).

    ``stage`` names the stage that gave up (``"trace"``, ``"match"`` ...), ``view`` the camera.
    """

    exit_status = 1

    def __init__(self, reason: str, *, stage: str = "", view: str = "") -> None:
        self.reason = reason
        self.stage = stage
        self.view = view
        where = stage + (f"[{view}]" if view else "")
        super().__init__(f"{where}: {reason}" if where else reason)
