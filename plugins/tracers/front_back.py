"""The paper's tracer: front propagation, turning point, end refinement, back propagation
(Lu et al. 2020, Section IV-C, Algorithm 2, Fig. 4-5)."""
from __future__ import annotations

import math
from typing import Any

import numpy as np
from pydantic import Field
from suturekit.framework.errors import ReconstructionError
from suturekit.framework.hookspecs import hookimpl

from ._common import (
    Trace,
    TracerParams,
    check_inputs,
    find_thread,
    finish,
    given_end,
    quick_pixels,
    straighten,
    walk_step,
)
from ._ends import arrival_peaks, longest_thread
from ._plugin import TracerPlugin
from ._thread import end_in_roi
from ._walk import arrival_slope, back_propagation, descent_path, front_propagation, ring_branches
from .geodesic import GeodesicParams, thread_end


class FrontBackParams(TracerParams):
    chi: int = Field(10, ge=1, le=1000, description="turning-point tolerance χ: stop when this many path points have larger arrival times than the current one (Fig. 5)")
    roi_size_px: int = Field(41, ge=3, le=401, description="side (px) of the region of interest around the turning point in which the end is refined")
    step_px: int | None = Field(None, ge=1, le=20, description="walk step radius r (candidates on the ring at distance r, the (2r+1)² square frozen); 1 is the paper's 8-neighbour rule; None: the thread's half-width near the tip + 1")
    tie: float = Field(1.5, ge=0, le=10, description="front propagation: candidates at most this many typical step increases later than the current point tie, and the strongest filter response among them wins (0: eq. 22 alone)")
    straightness: float = Field(1.0, ge=0, le=10, description="front propagation: among tied candidates, the response is credited this fraction of the thread's ridge level times the cosine of the turn (0: no preference for going straight)")
    extend: bool = Field(True, description="after the end is refined in the RoI, carry on to the thread's farthest pixel in arrival time (the geodesic end) if the way down from it passes through that end: the front walk stopped short")
    candidates: int = Field(8, ge=0, le=64, description="also weigh this many other ends — p_turn, the geodesic end and the latest thread pixels of the front's branches — and keep the one whose way down carries the thread farthest (`longest_thread`; 0: the paper's end alone)")
    max_off_thread_px: float = Field(30.0, gt=0, le=1000, description="front propagation also stops after this many px off the thread (off the mask or below on_level); the turning point is then the last point on it (a ridge potential's front does not turn round the end)")


def trace_front_back(
    time: np.ndarray,
    response: np.ndarray,
    mask: np.ndarray,
    tip: np.ndarray,
    params: FrontBackParams | None = None,
    *,
    valid: np.ndarray | None = None,
    end: tuple[float, float] | None = None,
    **options: Any,
) -> Trace:
    """Trace the thread from the tip on the arrival map, as Algorithm 2 does.

    1. the tip's thread: the component of ``mask`` nearest the tip (`thread_component`); none
       within ``snap_px``: the tip is on background;
    2. front propagation from the tip (eq. 22, frozen set, Fig. 4) to the turning point p_turn
       (tolerance χ, Fig. 5), or to where the walk leaves the thread (`front_propagation`); where
       several lines leave the tip (`ring_branches`) each is walked and the longest walk is kept;
    3. end refinement (the rule chosen here for "refined with the filter's mask"): in the RoI of
       side ``roi_size_px`` centred on p_turn, the end p_e is the mask pixel with the largest
       arrival time among those that look like the thread — crossed by the front at most
       ``max_slowdown`` times slower than along the walk (arrival-map slope, eq. 12), with a
       response of at least ``on_level`` times the walk's ridge level, and reached no later than
       the thread's pace allows from p_turn: the far end along the thread, not its slow blurred
       rim, a fainter line carrying on from the end, nor clutter behind a slow gap;
    4. with ``extend``: if the thread's farthest pixel in arrival time (`thread_end`) lies beyond
       p_e on the same way down to the tip, the walk stopped short and that pixel is p_e;
    5. back propagation from p_e down to the tip (M = 0) with the same minimal-step rule; a
       stretch of it that swings off the thread's line into a blob beside it and back is cut
       to its chord (``detour_px``, `cut_detours`; each candidate end's way down as well);
    6. with ``candidates``: other ends are weighed against p_e (`longest_thread`) — p_turn, the
       geodesic end and the latest thread pixels of the front's branches (`arrival_peaks`) —
       by how far their way down (back propagation) carries the thread: along the refined
       path, up to its first corner sharper than ``max_turn_deg`` (`first_corner`) and to
       where the thread's response ends (`thread_extent`). p_turn must beat p_e by a quarter of
       the RoI (the RoI's latest pixel may lie behind p_turn on a faint thread), the others by
       two RoIs (a long clutter branch can pass for thread): a walk that went astray into a
       patch of clutter is repaired, a sound one kept;
    7. the path is checked (long enough, on the thread) and finished (`finish`): moved onto the
       centreline with sub-pixel accuracy (`refine_centerline`), cut at a corner in its last
       ``hook_px`` (a hook onto a blob or crease beside the end), at its first sharp turn
       where another line joins the thread (``junction_turn_deg``, `junction_corner`: the path
       turned off the thread's end onto a crease it ends on) and where the thread's
       response ends for good (`thread_extent`: the mass across it falls below ``tail_level``
       of its median, or it widens ``tail_widening`` times, and does not fade out gradually),
       and its end placed where the response along the axis falls off (`locate_end`).

    ``time`` is the arrival map from the tip (inf where not reached), ``response`` the filter
    response, ``mask`` the thread mask, ``tip`` (x, y); all in the same (rectified) pixels.
    ``valid`` (optional bool map) limits the thread to those pixels (e.g. the rectified pixels
    that show the original image, `valid_region`). ``end`` (x, y), if given, is the end: steps
    2-4 and 6 are skipped and the path is its way down (step 5), then finished (step 7) — the
    end found from the other view (`stereo_retrace`). Options are the fields of
    `FrontBackParams`. Raises ReconstructionError when there is no thread to trace.

    Where this departs from the paper, and why (each can be turned off to get the paper's rule):
    the walk steps on a ring of radius ``step_px`` (1 is the paper's 8-neighbourhood), since on
    a thread several pixels wide the 1-pixel walk circles the tip along its own iso-time lines;
    near-ties of eq. 22 go to the strongest, straightest candidate (``tie``, ``straightness``),
    since a saturated potential cannot tell the centreline from the flanks nor the thread from a
    fainter crossing line; and the walk also stops where it leaves the thread
    (``max_off_thread_px``, ``on_level``), since a ridge potential's front does not come back
    round the far end as the boundary potential's does (Fig. 5); several lines leaving the tip
    are each walked, and the walk may be extended (``extend``); other ends are weighed
    (``candidates``, 0: off), and the centreline is cut where it stops being the thread
    (``hook_px``, ``tail_level``, 0: off), since a walk or a way down can run on past the end
    onto whatever the mask joins to it.
    """
    p = params if params is not None else FrontBackParams(**options)
    time, response, mask, tip_px = check_inputs(time, response, mask, tip, valid)
    thread = find_thread(mask, tip_px, p)
    step = p.step_px if p.step_px is not None else walk_step(thread)

    ways: dict[tuple[int, int], np.ndarray] = {}

    def way_down(e: tuple[int, int]) -> np.ndarray:
        # each end's way down once (the end found first is also the first candidate weighed)
        key = (int(e[0]), int(e[1]))
        if key not in ways:
            ways[key] = straighten(back_propagation(time, key, step=step), thread, p)
        return ways[key]

    if end is not None:
        return finish(way_down(given_end(time, end)), response, mask, p, tip=tip, region=thread.pixels)
    # several lines may leave the tip (a distractor, a crease, the thread's own shadow): walk
    # each and keep the walk that goes farthest along a line before it turns
    walks = [
        front_propagation(
            time, tip_px, p.chi, step=step, thread=mask, max_off_thread=math.ceil(p.max_off_thread_px / step),
            response=response, tie=p.tie, on_level=p.on_level, first=first, straightness=p.straightness,
        )
        for first in (ring_branches(time, mask, tip_px, step) or [None])
    ]
    front = max(walks, key=lambda f: f.turning_index)
    walked = front.path[1 : front.turning_index + 1]
    pace = float(np.median(arrival_slope(time, walked[:, 0], walked[:, 1]))) if len(walked) else np.inf
    turning = (int(front.path[front.turning_index, 0]), int(front.path[front.turning_index, 1]))
    # reachable from the turning point at the thread's pace: not clutter behind a slow gap
    reach = float(time[turning[1], turning[0]]) + p.roi_size_px * p.max_slowdown * pace
    level = p.on_level * front.ridge_level if np.isfinite(front.ridge_level) else 0.0
    candidates = quick_pixels(
        time, mask, pace * p.max_slowdown, max_time=reach, response=response, min_response=level,
        around=turning, radius=p.roi_size_px // 2,
    )
    end = end_in_roi(time, candidates, turning, p.roi_size_px)
    if end is None:
        # nothing in the RoI passes the end's tests (the walk turned on a faint stretch, its
        # response below on_level, or crossed slowly): p_turn itself, the paper's estimate before
        # the refinement, is the first end, and the other candidates below are weighed against it
        if not np.isfinite(time[turning[1], turning[0]]):
            raise ReconstructionError(f"no thread pixel within the {p.roi_size_px} px region around the turning point {turning}")
        end = turning
    far_params = GeodesicParams(on_level=p.on_level, fade_relays=p.fade_relays, fade_floor=p.fade_floor)
    far = thread_end(time, response, mask, thread, far_params) if p.extend or p.candidates else None
    if p.extend:
        end = _extend_along_thread(time, far, end, step)
    contour = way_down(end)
    if p.candidates > 0:
        # p_turn, the paper's own end estimate, needs a small lead; the others, anywhere on the
        # thread's component, a large one (a long clutter branch can pass for thread)
        others = [(turning, p.roi_size_px / 4)]
        if far is not None:
            others.append((far, 2.0 * p.roi_size_px))
        threadlike = quick_pixels(time, thread.pixels, pace * p.max_slowdown, response=response, min_response=level)
        others += [(e, 2.0 * p.roi_size_px) for e in arrival_peaks(time, threadlike, p.roi_size_px // 2, p.candidates)]
        chosen = longest_thread(
            [(end, 0.0), *others], way_down, response, mask,
            reference=contour, level=p.tail_level, max_off_thread=p.max_off_thread, bridge_px=p.bridge_px,
            max_widening=p.tail_widening, max_turn_deg=p.max_turn_deg,
        )
        if chosen is not None:
            end, contour = chosen
    return finish(contour, response, mask, p, turning_point=front.turning_point, front=front.path[: front.turning_index + 1], tip=tip, region=thread.pixels)


def _extend_along_thread(time, far: tuple[int, int] | None, end: tuple[int, int], step: int):
    """If the thread's farthest pixel in arrival time ``far`` (`thread_end`, the geodesic
    tracer's end) lies beyond ``end`` on the same way down to the tip — its steepest descent
    passes through ``end`` — the front walk stopped short (a shadow strand beside the thread, a
    faint stretch) and that pixel is the end."""
    if far is None or not time[far[1], far[0]] > time[end[1], end[0]]:
        return end
    way = descent_path(time, far)
    gap = np.hypot(way[:, 0] - end[0], way[:, 1] - end[1]).min()
    return far if gap <= step + 1 else end


class FrontBack(TracerPlugin):
    """Front and back propagation on the arrival map with a frozen set (Lu et al. 2020, Algorithm 2)."""

    name = "front-back"
    Params = FrontBackParams

    trace_function = staticmethod(trace_front_back)


@hookimpl
def suturekit_register_plugins(register) -> None:
    register(FrontBack)
