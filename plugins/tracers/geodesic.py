"""The classical minimal-path tracer: the farthest thread pixel in arrival time is the end, the
steepest descent of the arrival map from it is the path (Cohen and Kimmel; Benmansour et al.)."""
from __future__ import annotations

from typing import Any

import numpy as np
from pydantic import Field

from suturekit.framework.errors import ReconstructionError
from suturekit.framework.plugin import StageContext, Tracer

from ._common import Trace, TracerParams, check_inputs, find_thread, finish, run_plugin
from ._thread import farthest_pixel
from ._walk import arrival_slope, descent_path

try:  # the lead adds the hook markers; until then the function is plain
    from suturekit.framework.hookspecs import hookimpl
except ImportError:  # pragma: no cover
    def hookimpl(fn):  # type: ignore[no-redef]
        return fn


class GeodesicParams(TracerParams):
    pace_quantile: float = Field(0.1, gt=0, lt=1, description="the thread's pace is this quantile of the arrival-map slope over the tip's mask component")


def trace_geodesic(
    time: np.ndarray,
    response: np.ndarray,
    mask: np.ndarray,
    tip: np.ndarray,
    params: GeodesicParams | None = None,
    **options: Any,
) -> Trace:
    """Trace the thread as the minimal path from its far end back to the tip.

    1. the tip's thread: the component of ``mask`` nearest the tip (`thread_component`);
    2. the end: the pixel of that component with the largest finite arrival time M (eq. 11), the
       point the front reached last along the thread — among the pixels the front crossed at the
       thread's pace (arrival-map slope at most ``max_slowdown`` times the ``pace_quantile``
       quantile of the component's slopes), so that the slow blurred rim and clutter stuck to
       the thread, reached late only because they are slow, do not count;
    3. the path: discrete steepest descent of M from the end to the tip (`descent_path`); the
       minimal path of eq. 11 is the gradient descent of M, and an arrival map has no minimum but
       the source, so the descent cannot get stuck;
    4. the same checks, sub-pixel centreline and end placement as the front-back tracer.

    Options are the fields of `GeodesicParams`. Raises ReconstructionError when there is no thread.
    """
    p = params if params is not None else GeodesicParams(**options)
    time, response, mask, tip_px = check_inputs(time, response, mask, tip)
    thread = find_thread(mask, tip_px, p)
    ys, xs = np.nonzero(thread.pixels)
    slopes = arrival_slope(time, xs, ys)
    finite = slopes[np.isfinite(slopes)]
    pace = float(np.quantile(finite, p.pace_quantile)) if len(finite) else np.inf
    quick = np.zeros_like(thread.pixels)
    keep = slopes <= pace * p.max_slowdown
    quick[ys[keep], xs[keep]] = True
    end = farthest_pixel(time, quick)
    if end is None:
        raise ReconstructionError("the front reached no pixel of the tip's thread")
    contour = descent_path(time, end)
    return finish(contour, response, mask, p)


class Geodesic(Tracer):
    """Farthest thread pixel in arrival time, then steepest descent back to the tip."""

    name = "geodesic"
    Params = GeodesicParams

    def run(self, inputs: dict[str, Any], ctx: StageContext) -> dict[str, Any]:
        return run_plugin(trace_geodesic, self.params, inputs, ctx)  # type: ignore[arg-type]


@hookimpl
def suturekit_register_plugins(register) -> None:  # noqa: ANN001
    register(Geodesic)
