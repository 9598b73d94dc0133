"""Tracers: from the arrival-time map and the tip to the ordered centreline (Section IV-C).

- ``front-back`` (`FrontBack`, `trace_front_back`): the paper's front propagation with a frozen
  set, turning point, end refinement in a region of interest and back propagation (Algorithm 2,
  Fig. 4-5), made robust to wide threads, crossings and clutter (see `trace_front_back`).
- ``geodesic`` (`Geodesic`, `trace_geodesic`): the classical minimal path — the thread pixel
  farthest from the tip in arrival time, then the steepest descent back to the tip.

Both weigh several candidate ends by how far their way down carries the thread
(`longest_thread`), and end with the same sub-pixel centreline, cut where the thread stops
(`refine_centerline`, `thread_extent`, `first_corner`, `junction_corner`, `locate_end`; a thread
whose response has a ridge along each rim, a dark thread with a specular stripe, is centred
between them: `twin_spread`, ``twin_ridges``, and where both views' are, carried on along its rims
past the traced ends: `walk_on_rims`, ``twin_rim_walk_px``); the ways down are cleared of detours into blobs
beside the thread (`cut_detours`). Once both views are
traced, the plugins check the two traces against each other (`stereo_check`): the other end lies
on one rectified row in both views, and a view whose end is far off the other's end row is traced
again from candidate ends on that row (`stereo_retrace`; `trace_front_back(..., end=...)` and
`trace_geodesic(..., end=...)` trace from a given end). The pure functions work on numpy arrays
without the framework; points are (x, y) pixels.
"""
from ._centerline import (
    locate_end,
    polyline_length,
    refine_centerline,
    resample_polyline,
    ridge_halfwidth,
    ridge_offsets,
    smooth_polyline,
    twin_spread,
    walk_on_rims,
)
from ._common import Trace, TracerParams, valid_region
from ._corner import branches_around, first_corner, junction_corner, turn_angles
from ._detour import cut_detours, find_detours
from ._ends import arrival_peaks, longest_thread, thread_length
from ._extent import response_mass, thread_extent, thread_profile
from ._thread import ThreadComponent, thread_component
from ._walk import (
    FrontPropagation,
    arrival_slope,
    back_propagation,
    descent_path,
    front_propagation,
    ring_branches,
)
from .front_back import FrontBack, FrontBackParams, trace_front_back
from .geodesic import Geodesic, GeodesicParams, thread_end, trace_geodesic

__all__ = [
    "FrontBack",
    "FrontBackParams",
    "FrontPropagation",
    "Geodesic",
    "GeodesicParams",
    "ThreadComponent",
    "Trace",
    "TracerParams",
    "arrival_peaks",
    "arrival_slope",
    "back_propagation",
    "branches_around",
    "cut_detours",
    "descent_path",
    "find_detours",
    "first_corner",
    "front_propagation",
    "junction_corner",
    "locate_end",
    "longest_thread",
    "polyline_length",
    "refine_centerline",
    "resample_polyline",
    "response_mass",
    "ridge_halfwidth",
    "ridge_offsets",
    "ring_branches",
    "smooth_polyline",
    "thread_component",
    "thread_end",
    "thread_extent",
    "thread_length",
    "thread_profile",
    "trace_front_back",
    "trace_geodesic",
    "turn_angles",
    "twin_spread",
    "valid_region",
    "walk_on_rims",
]
