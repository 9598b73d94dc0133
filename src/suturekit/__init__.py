"""suturekit: find a surgical suture thread in a calibrated stereo pair and reconstruct it in 3D.

The public surface for calling it from your own code::

    import suturekit
    result = suturekit.run_pipeline("paper", left="L.png", right="R.png", calib="stereo.yml")

Algorithms are usable without the framework, e.g. ``suturekit.plugins.filters.frangi`` and
``suturekit.plugins.solvers.arrival_time``.
"""
from __future__ import annotations

from typing import Any

__version__ = "0.1.0"

# The framework imports OpenCV, numpy and the plugins: loaded on first use, so that
# ``import suturekit`` (and ``suturekit --help``) stays quick.
_LAZY = {
    "run_pipeline": "suturekit.framework.api",
    "prepare_pipeline": "suturekit.framework.api",
    "RunOutput": "suturekit.framework.api",
    "UsageError": "suturekit.framework.errors",
    "ReconstructionError": "suturekit.framework.errors",
}

__all__ = ["__version__", *_LAZY]


def __getattr__(name: str) -> Any:
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'suturekit' has no attribute {name!r}")
    import importlib

    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(__all__)
