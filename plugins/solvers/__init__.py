"""Solver plugins: arrival-time maps from the tip over the potential (paper eq. 11-21)."""

from .fast_marching import COMBINES, DEFAULT_COMBINE, SCHEMES, arrival_time

__all__ = ["COMBINES", "DEFAULT_COMBINE", "SCHEMES", "arrival_time"]
