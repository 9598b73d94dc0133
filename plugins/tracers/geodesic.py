"""The classical minimal-path tracer: the farthest thread pixel in arrival time is the end, the
steepest descent of the arrival map from it is the path (Cohen and Kimmel; Benmansour et al.)."""
from __future__ import annotations

from typing import Any

import numpy as np
from pydantic import Field
from suturekit.framework.errors import ReconstructionError
from suturekit.framework.hookspecs import hookimpl

from ._common import Trace, TracerParams, check_inputs, find_thread, finish, given_end, straighten
from ._ends import arrival_peaks, longest_thread
from ._plugin import TracerPlugin
from ._walk import arrival_slope, descent_path


class GeodesicParams(TracerParams):
    max_slowdown: float = Field(3.0, gt=1, description="end candidates must have been crossed by the front at most this many times slower than the thread near the tip (arrival-map slope, eq. 12); tight, since the largest arrival time favours slow pixels")
    candidates: int = Field(32, ge=0, le=64, description="also weigh the latest thread pixels of this many of the front's branches as ends and keep the one whose way down carries the thread farthest (`longest_thread`; 0: the farthest pixel alone)")
    peak_radius_px: int = Field(20, ge=1, le=200, description="a branch end is the latest thread pixel within this radius (px)")
    detour_px: float = Field(0.0, ge=0, le=200, description="as for front-back (`cut_detours`), but off by default: on the untouched seed sets 1700/1900/2100 of bench/tracers.py it cost the geodesic tracer one trace of 210 (and won one of 420 on the tuning seeds)")
    near_tip_px: int = Field(20, ge=3, le=200, description="the thread's pace, ridge level and the background's slope are measured within this distance (px) of the tip")


def _pace_and_ridge(time, response, xs: np.ndarray, ys: np.ndarray) -> tuple[float, float] | None:
    """The thread's pace (lower quartile of the arrival-map slope) and ridge level (90th
    percentile of the response) over the pixels (xs, ys); None where the front crossed none."""
    slope = arrival_slope(time, xs, ys)
    slope = slope[np.isfinite(slope) & (slope > 0)]
    if len(slope) == 0:
        return None
    return float(np.quantile(slope, 0.25)), float(np.quantile(response[ys, xs], 0.9))


def _near_tip(time, response, mask, thread, p: GeodesicParams):
    """The thread's pace (arrival-map slope), ridge level and the background's slope near the
    tip; None if the front crossed no thread pixel there."""
    h, w = time.shape
    ax, ay = thread.anchor
    r = p.near_tip_px
    x0, x1, y0, y1 = max(ax - r, 0), min(ax + r + 1, w), max(ay - r, 0), min(ay + r + 1, h)
    near_y, near_x = np.nonzero(thread.pixels[y0:y1, x0:x1])
    measured = _pace_and_ridge(time, response, near_x + x0, near_y + y0)
    if measured is None:
        return None
    pace, ridge = measured
    bg_y, bg_x = np.nonzero(~mask[y0:y1, x0:x1] & np.isfinite(time[y0:y1, x0:x1]))
    background = arrival_slope(time, bg_x + x0, bg_y + y0)
    background = background[np.isfinite(background)]
    budget = float(np.quantile(background, 0.9)) if len(background) else np.inf
    return pace, ridge, budget


def threadlike_pixels(time, response, mask, thread, p: GeodesicParams) -> np.ndarray:
    """The mask pixels that look like the thread at the tip (see `thread_end`)."""
    out = np.zeros(mask.shape, dtype=bool)
    near = _near_tip(time, response, mask, thread, p)
    if near is None:
        return out
    pace, ridge, budget = near
    reached = np.isfinite(time)
    cols, rows = np.flatnonzero(reached.any(axis=0)), np.flatnonzero(reached.any(axis=1))
    x0, y0 = int(cols[0]), int(rows[0])  # only where the front got to
    ys, xs = np.nonzero(mask[y0 : int(rows[-1]) + 1, x0 : int(cols[-1]) + 1])
    xs, ys = xs + x0, ys + y0
    t = time[ys, xs]
    keep = np.isfinite(t) & (t < budget) & (response[ys, xs] >= p.on_level * ridge)
    ys, xs = ys[keep], xs[keep]
    keep = arrival_slope(time, xs, ys) <= p.max_slowdown * pace
    out[ys[keep], xs[keep]] = True
    return out


def thread_end(
    time: np.ndarray, response: np.ndarray, mask: np.ndarray, thread, p: GeodesicParams,
    pixels: np.ndarray | None = None,
) -> tuple[int, int] | None:
    """The far end: the thread pixel with the largest arrival time.

    Thread pixels are mask pixels that look like the thread at the tip — crossed by the front at
    most ``max_slowdown`` times slower than there (arrival-map slope, eq. 12), with a response of
    at least ``on_level`` times the ridge level there — and that the front reached without
    crossing background: in less time than one pixel of background costs (the background's
    slope near the tip). So the thread's slow blurred rim, faint clutter and anything joined to
    the thread only across background do not count, however late the front got there.
    ``pixels``: those thread pixels if already found (`threadlike_pixels`).
    """
    if pixels is None:
        pixels = threadlike_pixels(time, response, mask, thread, p)
    ys, xs = np.nonzero(pixels)
    if len(ys) == 0:
        return None
    best = int(np.argmax(time[ys, xs]))
    end = int(xs[best]), int(ys[best])
    return relay_thread_end(time, response, mask, thread, p, end) if p.fade_relays > 0 else end


def relay_thread_end(
    time: np.ndarray, response: np.ndarray, mask: np.ndarray, thread, p: GeodesicParams, end: tuple[int, int],
) -> tuple[int, int]:
    """The far end carried on along a thread that fades (a dark scene lit from one side).

    A thread pixel must answer ``on_level`` times the ridge level at the tip (`thread_end`), so
    the last stretch of a thread that fades towards its far end does not count. Up to
    ``fade_relays`` times, the ridge level and pace are measured again within ``near_tip_px`` of
    the end found (the thread pixels the front reached no later), and the thread pixels reached
    later that answer ``on_level`` times that level, at most ``max_slowdown`` times slower than
    that pace and within the background budget, give a later end: a gradual fade is followed, a
    step down onto fainter clutter is not. A relay stops where the level there is no lower than
    the tip's (nothing faded), below ``fade_floor`` of it, or nothing later qualifies."""
    near = _near_tip(time, response, mask, thread, p)
    if near is None:
        return end
    _, tip_ridge, budget = near
    height, width = time.shape
    r = p.near_tip_px
    later_pool = None  # the thread pixels a relay may reach (within the budget), found once
    for _ in range(p.fade_relays):
        ex, ey = end
        x0, y0 = max(ex - r, 0), max(ey - r, 0)
        rows, cols = slice(y0, min(ey + r + 1, height)), slice(x0, min(ex + r + 1, width))
        # only the end's neighbourhood until a relay runs: most threads do not fade
        ys, xs = np.nonzero(thread.pixels[rows, cols] & np.isfinite(time[rows, cols]))
        xs, ys = xs + x0, ys + y0
        earlier = time[ys, xs] <= time[ey, ex]
        if earlier.sum() < 5:
            break
        measured = _pace_and_ridge(time, response, xs[earlier], ys[earlier])
        if measured is None or not p.fade_floor * tip_ridge <= measured[1] < tip_ridge:
            break
        pace, ridge = measured
        if later_pool is None:
            pool_ys, pool_xs = np.nonzero(thread.pixels & (time < budget))  # finite, reached
            later_pool = (pool_xs, pool_ys, time[pool_ys, pool_xs], response[pool_ys, pool_xs],
                          arrival_slope(time, pool_xs, pool_ys))
        pool_xs, pool_ys, pool_t, pool_response, pool_slope = later_pool
        later = (pool_t > time[ey, ex]) & (pool_response >= p.on_level * ridge) & (pool_slope <= p.max_slowdown * pace)
        xs, ys = pool_xs[later], pool_ys[later]
        if len(xs) == 0:
            break
        best = int(np.argmax(time[ys, xs]))
        if abs(int(xs[best]) - ex) + abs(int(ys[best]) - ey) < 2:
            break
        end = int(xs[best]), int(ys[best])
    return end


def trace_geodesic(
    time: np.ndarray,
    response: np.ndarray,
    mask: np.ndarray,
    tip: np.ndarray,
    params: GeodesicParams | None = None,
    *,
    valid: np.ndarray | None = None,
    end: tuple[float, float] | None = None,
    **options: Any,
) -> Trace:
    """Trace the thread as the minimal path from its far end back to the tip.

    1. the tip's thread: the component of ``mask`` nearest the tip (`thread_component`);
    2. the end: the thread pixel with the largest finite arrival time M (eq. 11), the point the
       front reached last along the thread (`thread_end`);
    3. the path: discrete steepest descent of M from the end to the tip (`descent_path`); the
       minimal path of eq. 11 is the gradient descent of M, and an arrival map has no minimum but
       the source, so the descent cannot get stuck; with ``detour_px`` (off by default) a swing
       off the thread's line into a blob beside it and back is cut to its chord (`cut_detours`);
    4. with ``candidates``: the latest thread pixels of the front's branches (`arrival_peaks`,
       within ``peak_radius_px``) are weighed against that end by how far their way down
       carries the thread (`longest_thread`: along the refined path, up to its first corner
       sharper than ``max_turn_deg`` and to where the thread's response ends); another end
       must beat the farthest pixel by half the peak radius. The farthest pixel is often on
       clutter the thread touches, reached last though its way down leaves the thread;
    5. the same checks, sub-pixel centreline, cuts and end placement as the front-back tracer
       (`finish`).

    ``valid`` (optional bool map) limits the thread to those pixels (e.g. the rectified pixels
    that show the original image, `valid_region`). ``end`` (x, y), if given, is the end: the
    path is its way down (step 3), then finished (step 5) — the end found from the other view
    (`stereo_retrace`). Options are the fields of `GeodesicParams`. Raises ReconstructionError
    when there is no thread.
    """
    p = params if params is not None else GeodesicParams(**options)
    time, response, mask, tip_px = check_inputs(time, response, mask, tip, valid)
    thread = find_thread(mask, tip_px, p)

    ways: dict[tuple[int, int], np.ndarray] = {}

    def way_down(e: tuple[int, int]) -> np.ndarray:
        # each end's way down once (the end found first is also the first candidate weighed)
        key = (int(e[0]), int(e[1]))
        if key not in ways:
            ways[key] = straighten(descent_path(time, key), thread, p)
        return ways[key]

    if end is not None:
        return finish(way_down(given_end(time, end)), response, mask, p, tip=tip, region=thread.pixels)
    threadlike = threadlike_pixels(time, response, mask, thread, p)
    end = thread_end(time, response, mask, thread, p, threadlike)
    if end is None:
        raise ReconstructionError("the front reached no thread pixel but across background: the path would leave the thread")
    contour = way_down(end)
    if p.candidates > 0:
        peaks = arrival_peaks(time, threadlike, p.peak_radius_px, p.candidates)
        chosen = longest_thread(
            [(end, 0.0), *((e, p.peak_radius_px / 2) for e in peaks)], way_down, response,
            mask, reference=contour, level=p.tail_level, max_off_thread=p.max_off_thread, bridge_px=p.bridge_px,
            max_widening=p.tail_widening, max_turn_deg=p.max_turn_deg,
        )
        if chosen is not None:
            end, contour = chosen
    return finish(contour, response, mask, p, tip=tip, region=thread.pixels)


class Geodesic(TracerPlugin):
    """Farthest thread pixel in arrival time, then steepest descent back to the tip."""

    name = "geodesic"
    Params = GeodesicParams

    trace_function = staticmethod(trace_geodesic)


@hookimpl
def suturekit_register_plugins(register) -> None:
    register(Geodesic)
