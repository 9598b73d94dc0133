"""suturekit: find a surgical suture thread in a calibrated stereo pair and reconstruct it in 3D.

The public surface for calling it from your own code::

    import suturekit
    result = suturekit.run_pipeline("paper", left="L.png", right="R.png", calib="stereo.yml")

Algorithms are usable without the framework, e.g. ``suturekit.plugins.filters.frangi`` and
``suturekit.plugins.solvers.arrival_time``.
"""
from __future__ import annotations

__version__ = "0.1.0"

__all__ = ["__version__"]
