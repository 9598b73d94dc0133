"""Tracers: from the arrival-time map and the tip to the ordered centreline (Section IV-C).

- ``front-back`` (`FrontBack`): the paper's front propagation with a frozen set, turning point,
  end refinement in a region of interest and back propagation (Algorithm 2, Fig. 4-5).
- ``geodesic`` (`Geodesic`): the farthest thread pixel in arrival time and the steepest descent.

The pure functions work on numpy arrays without the framework.
"""
from ._centerline import (
    locate_end,
    polyline_length,
    refine_centerline,
    resample_polyline,
    smooth_polyline,
)
from ._common import Trace, TracerParams
from ._thread import ThreadComponent, thread_component
from ._walk import FrontPropagation, back_propagation, descent_path, front_propagation
from .front_back import FrontBack, FrontBackParams, trace_front_back
from .geodesic import Geodesic, GeodesicParams, trace_geodesic

__all__ = [
    "FrontBack",
    "FrontBackParams",
    "FrontPropagation",
    "Geodesic",
    "GeodesicParams",
    "ThreadComponent",
    "Trace",
    "TracerParams",
    "back_propagation",
    "descent_path",
    "front_propagation",
    "locate_end",
    "polyline_length",
    "refine_centerline",
    "resample_polyline",
    "smooth_polyline",
    "thread_component",
    "trace_front_back",
    "trace_geodesic",
]
