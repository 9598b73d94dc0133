"""The interpolated matcher: sub-pixel row intersections, ordered along the thread.

An improvement on the paper's row matching (Section IV-C, Fig. 7). In a rectified pair a 3D point
has the same row in both views, so a left centreline point at row y pairs with the point where
the right centreline crosses row y. Here that crossing is found to sub-pixel precision by
interpolating between the right samples, not by taking the nearest sample. Three things make it
robust where plain row matching fails:

1. **Order along the thread.** A row may cross the right centreline several times (an S-shape, a
   loop). Among all crossings, dynamic programming picks, for the left points in order, the
   longest chain that also advances along the right centreline (monotone in arc length on both
   sides) and whose disparity changes continuously along the thread (ties broken by the
   smallest difference in relative arc position and the smoothest disparity), so each crossing
   pairs with its counterpart.
2. **Nearly horizontal stretches.** Where the thread runs along the rows (``|dy/ds|`` below
   ``horizontal_slope`` in either view) a row meets it at a grazing angle and a tiny row error
   moves the crossing far along x. Such points are not row matched; their disparity is
   interpolated along the left arc length from the well-conditioned matches on either side,
   then pulled towards the grazing crossings there as far as the centrelines' noise (measured
   on the good matches) lets them be trusted: fully for clean centrelines, hardly for noisy.
3. **Bad row matches.** Where one view's centreline has a kink (a hook at a highlight, a corner
   cut) its row crossings there jump away from the thread's disparity, yet stay within the
   chain's loose continuity bound; interpolated across a stretch along the rows next to it, one
   such jump tilts the whole stretch (+14 % of length on a synthetic porcine-bright scene). A
   row match whose disparity lies more than ``outlier_px`` from the Theil-Sen line through its
   ``outlier_window`` neighbours on either side (`robust_disparity_outliers`) is dropped before
   anything is interpolated from it.
4. **The ends.** The tip and the end pair with each other when their rows agree (and their
   disparity fits the nearest row match), which anchors the disparity at the ends of the thread.
5. **Seen in both views.** An interpolated disparity must put its right point on the right
   centreline (within ``max_right_offset_px``). Where one tracer ran on past the thread's end
   (onto a crease, a highlight) and the other did not, the overshoot has no partner in the other
   view; extrapolating the last disparity over it would add a stretch of thread that neither
   view supports.
6. **From the images** (``photometric``, off by default, on in ``best``). The row crossings carry
   both views' tracing errors into the disparity; with ``photometric`` it is then measured by
   comparing a strip along the thread in the left image with the right image shifted along the
   row (`photometric.refine_disparity`), so only the left trace's error is left, and across the
   thread, where it moves the depth least. A stretch along the rows between measured points is
   interpolated anew from the measured disparities (`refill_gaps`, ``photometric_refill``): the
   row matches' interpolation across it swings with end slopes that both views' tracing errors
   throw off. With ``photometric_rows`` such a stretch is then measured too, with longer patches
   bent with the thread (`photometric.refine_along_rows`): its gentle bends and its grain line
   up at one shift, which catches a thread that arches off the tissue along the rows (a bump of
   several px in disparity that an interpolation from the stretch's ends cannot know of).
   With ``photometric_path`` a stretch where the right trace itself wandered off the thread, so
   that its row crossings are 10-40 px off, is found and repaired from the left centreline
   alone (`photometric.repair_disparity`: one path through the strips' differences at every
   disparity, taken where it parts from the measured disparity and matches clearly better).

Matched right points are returned on the same row as their left points, so eq. 23 applies
directly. `match_interpolated` is the pure function; `Interpolated` the plugin.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import Field
from suturekit.framework.errors import ReconstructionError
from suturekit.framework.reconstruct import robust_disparity_outliers
from suturekit.framework.hookspecs import hookimpl
from suturekit.framework.plugin import Input, Matcher, Params, StageContext
from suturekit.framework.types import IMAGE

from . import _photometric
from .photometric import measure_end, refine_along_rows, refine_disparity, repair_disparity
from .polyline import (
    arc_length,
    clean_polyline,
    near_polyline,
    resample_by_count,
    resample_by_spacing,
    row_crossings,
    vertical_slope,
)


@dataclass(frozen=True)
class MatchedPoints:
    """Matched rectified points, row i of ``left`` paired with row i of ``right``, tip to end.

    ``interpolated`` marks pairs whose disparity was interpolated along the arc rather than
    found by a row crossing.
    """

    left: np.ndarray
    right: np.ndarray
    interpolated: np.ndarray


def _empty() -> MatchedPoints:
    return MatchedPoints(np.empty((0, 2)), np.empty((0, 2)), np.empty(0, dtype=bool))


def _side_slope(known_s: np.ndarray, known_d: np.ndarray, lo: float, hi: float, at: float) -> float | None:
    """The slope dd/ds at ``at`` of a least-squares parabola through the known disparities with
    lo <= s <= hi (a parabola, so that a curving profile does not bias the slope). None unless
    they cover most of the window with enough points: a slope from a few noisy points close
    together would swing the curve across the whole gap."""
    inside = (known_s >= lo) & (known_s <= hi)
    if inside.sum() < 6 or np.ptp(known_s[inside]) < 0.75 * (hi - lo):
        return None
    x = known_s[inside] - at
    _, slope_at, _ = np.polyfit(x, known_d[inside], 2)
    return float(slope_at)


def _interpolate_disparity(
    s: np.ndarray, known_s: np.ndarray, known_d: np.ndarray, window: float, max_slope: float
) -> np.ndarray:
    """Disparity at arc lengths ``s`` across the gaps between known ones.

    Across each gap a cubic Hermite curve joins the known values at its ends, with end slopes
    from parabolas fitted (least squares) to the known disparities within ``window`` on each side: a curving
    disparity profile is followed across a long gap, and the slopes are not thrown off by one
    noisy or corner-cut step the way a spline's or PCHIP's one-step differences are. Without
    enough support on a side, that side's slope is the gap's chord (a straight line); a slope of
    the opposite sign to the chord becomes the chord too (no overshoot), and none exceeds
    ``max_slope``. Constant beyond the first and last known values.
    """
    out = np.interp(s, known_s, known_d)  # linear: the fallback, and the ends
    gap = np.searchsorted(known_s, s, side="right") - 1
    inside = (gap >= 0) & (gap < len(known_s) - 1)
    for g in np.unique(gap[inside]):
        s0, s1, d0, d1 = known_s[g], known_s[g + 1], known_d[g], known_d[g + 1]
        width = s1 - s0
        chord = (d1 - d0) / width
        m0 = _side_slope(known_s, known_d, s0 - window, s0, s0)
        m1 = _side_slope(known_s, known_d, s1, s1 + window, s1)
        m0 = chord if m0 is None or m0 * chord < 0 else float(np.clip(m0, -max_slope, max_slope))
        m1 = chord if m1 is None or m1 * chord < 0 else float(np.clip(m1, -max_slope, max_slope))
        here = inside & (gap == g)
        t = (s[here] - s0) / width
        h00, h10, h01, h11 = 2 * t**3 - 3 * t**2 + 1, t**3 - 2 * t**2 + t, -2 * t**3 + 3 * t**2, t**3 - t**2
        out[here] = h00 * d0 + h10 * width * m0 + h01 * d1 + h11 * width * m1
    return out


def refill_gaps(points: np.ndarray, disparity: np.ndarray, measured: np.ndarray, window: float, max_slope: float,
                min_gap_px: float = 6.0) -> np.ndarray:
    """``disparity`` with each gap longer than ``min_gap_px`` (arc px) between ``measured`` points
    interpolated anew from the measured disparities (`_interpolate_disparity`: Hermite, slopes
    from the measured points on either side). The row matches' interpolation across a long
    stretch along the rows swings with its end slopes, which the tracing error of both views
    throws off; the measured disparities are steadier. Before the first and after the last
    measured point nothing changes."""
    out = np.asarray(disparity, dtype=np.float64).copy()
    known = np.flatnonzero(measured)
    if len(known) < 2:
        return out
    s = arc_length(points)
    gap = np.searchsorted(known, np.arange(len(s)), side="right") - 1
    inside = (gap >= 0) & (gap < len(known) - 1) & ~np.asarray(measured, dtype=bool)
    width = np.zeros(len(s))
    width[inside] = s[known[gap[inside] + 1]] - s[known[gap[inside]]]
    wide = inside & (width > min_gap_px)
    if wide.any():
        out[wide] = _interpolate_disparity(s[wide], s[known], out[known], window, max_slope)
    return out


def _row_noise(s: np.ndarray, d: np.ndarray, slope: np.ndarray) -> float:
    """The centrelines' noise in rows (px) implied by the row matches: a row error e moves a
    crossing by e / slope, so the matched disparities' jitter (a robust second-difference
    estimate) times the typical slope."""
    if len(d) < 5:
        return np.inf
    order = np.argsort(s)
    d = d[order]
    second = d[:-2] - 2.0 * d[1:-1] + d[2:]
    jitter = 1.4826 * np.median(np.abs(second)) / np.sqrt(6.0)
    return float(jitter * np.median(slope))


def _refine_with_weak_crossings(disparity, interpolated, weak_crossings, row_noise: float, prior_px: float):
    """Pull interpolated disparities towards the grazing row crossings there, as far as they
    can be trusted.

    A grazing crossing (slope below the threshold) is exact for exact centrelines but moves by
    row_noise / slope with noisy ones. Each interpolated point with such a crossing (the one
    nearest the interpolation) takes the shrinkage estimate
    ``d_I + r * prior^2 / (prior^2 + (row_noise / slope)^2)`` of its residual r: all of it when
    the centrelines are clean, almost none when they are noisy. Residuals beyond three standard
    deviations are ignored (another part of the thread)."""
    rows, d_weak, slope = weak_crossings
    if len(rows) == 0 or not np.isfinite(row_noise):
        return disparity
    on_interpolated = interpolated[rows]
    rows, d_weak, slope = rows[on_interpolated], d_weak[on_interpolated], slope[on_interpolated]
    if len(rows) == 0:
        return disparity
    residual = d_weak - disparity[rows]
    spread = row_noise / np.maximum(slope, 1e-3)
    variance = prior_px**2 + spread**2
    ok = np.abs(residual) <= 3.0 * np.sqrt(variance)
    rows, residual, variance, spread = rows[ok], residual[ok], variance[ok], spread[ok]
    if len(rows) == 0:  # every crossing another part of the thread
        return disparity
    # One crossing per point: the one closest to the interpolation.
    order = np.lexsort((np.abs(residual), rows))
    rows, residual, spread = rows[order], residual[order], spread[order]
    first = np.concatenate([[True], rows[1:] != rows[:-1]])
    rows, residual, spread = rows[first], residual[first], spread[first]
    out = disparity.copy()
    out[rows] += residual * prior_px**2 / (prior_px**2 + spread**2)
    return out


def _merge_close_crossings(row_idx, x, s, merge_px):
    """One crossing per (row, place): crossings of one row closer than ``merge_px`` along the
    arc (a jagged traced centreline crossing its row back and forth) become their mean."""
    order = np.lexsort((s, row_idx))
    row_idx, x, s = row_idx[order], x[order], s[order]
    new_group = np.ones(len(s), dtype=bool)
    new_group[1:] = (row_idx[1:] != row_idx[:-1]) | (np.diff(s) > merge_px)
    group = np.cumsum(new_group) - 1
    count = np.bincount(group)
    return (
        row_idx[new_group],
        np.bincount(group, weights=x) / count,
        np.bincount(group, weights=s) / count,
    )


# One more pair in the chain outweighs any total cost saving (each pair adds at most 1 + 1).
_CHAIN_REWARD = 10.0


def ordered_chain(
    left_index: np.ndarray,
    left_arc: np.ndarray,
    right_arc: np.ndarray,
    disparity: np.ndarray,
    cost: np.ndarray,
    *,
    max_disparity_step: float,
    max_disparity_slope: float,
    native: bool = True,
) -> np.ndarray:
    """Choose at most one candidate per left point: the chain with the most pairs whose right arc
    lengths increase strictly with the left index and whose disparity changes smoothly, then the
    least cost.

    Candidates are given by their left point (``left_index``, non-decreasing, at ``left_arc``
    along the left centreline), their position ``right_arc`` along the right one, their
    ``disparity`` and a ``cost`` in [0, 1]. Consecutive pairs of the chain must satisfy
    ``|d_j - d_i| <= max_disparity_step + max_disparity_slope * (s_j - s_i)`` (left arc): a true
    thread's disparity is continuous along it, a crossing with another part of the thread is
    not. The chain's cost adds, per pair, ``cost`` and the disparity change as a fraction of what
    is allowed. Dynamic programming over the candidates, O(C^2) vectorised. Returns the chosen
    candidates' indices in order. ``native``: the compiled loop (`_photometric.ordered_chain`, the
    same arithmetic in the same order: the same chain bit for bit), else numpy's.
    """
    n = len(left_index)
    if n == 0:
        return np.empty(0, dtype=np.intp)
    if native:
        return _photometric.ordered_chain(
            np.asarray(left_index, dtype=np.int64), left_arc, right_arc, disparity, cost,
            float(max_disparity_step), float(max_disparity_slope), _CHAIN_REWARD,
        ).astype(np.intp, copy=False)
    reward = _CHAIN_REWARD
    best = np.empty(n)
    back = np.full(n, -1, dtype=np.intp)
    starts = np.flatnonzero(np.concatenate([[True], left_index[1:] != left_index[:-1]]))
    stops = np.concatenate([starts[1:], [n]])
    for start, stop in zip(starts, stops):
        if stop - start == 1 and start > 0:
            # one candidate at this left point (the common case): the same arithmetic on 1-D
            # arrays, in half the numpy calls
            allowed = max_disparity_step + max_disparity_slope * (left_arc[start] - left_arc[:start])
            change = np.abs(disparity[start] - disparity[:start])
            feasible = (right_arc[:start] < right_arc[start]) & (change <= allowed)
            through = np.where(feasible, best[:start] - change / allowed, -np.inf)
            j = int(np.argmax(through))
            extend = through[j] > 0.0
            best[start] = (through[j] if extend else 0.0) + reward - cost[start]
            back[start] = j if extend else -1
            continue
        here = slice(start, stop)
        value = np.zeros(stop - start)  # a chain may start here
        arg = np.full(stop - start, -1, dtype=np.intp)
        if start > 0:
            allowed = max_disparity_step + max_disparity_slope * (left_arc[here, None] - left_arc[None, :start])
            change = np.abs(disparity[here, None] - disparity[None, :start])
            feasible = (right_arc[None, :start] < right_arc[here, None]) & (change <= allowed)
            through = np.where(feasible, best[None, :start] - change / allowed, -np.inf)
            j = np.argmax(through, axis=1)
            extend = through[np.arange(stop - start), j] > 0.0
            value = np.where(extend, through[np.arange(stop - start), j], 0.0)
            arg = np.where(extend, j, -1)
        best[here] = value + reward - cost[here]
        back[here] = arg
    chain = []
    c = int(np.argmax(best))
    while c >= 0:
        chain.append(c)
        c = int(back[c])
    return np.asarray(chain[::-1], dtype=np.intp)


def match_interpolated(
    left: np.ndarray,
    right: np.ndarray,
    *,
    keypoints: int | Literal["all"] = "all",
    spacing_px: float | None = None,
    horizontal_slope: float = 0.2,
    slope_window_px: float = 6.0,
    max_slope_ratio: float = 3.0,
    merge_px: float = 2.0,
    max_arc_gap: float = 0.5,
    max_disparity_step_px: float = 3.0,
    max_disparity_slope: float = 1.0,
    anchor_ends: bool = True,
    end_row_tolerance_px: float = 3.0,
    max_extrapolation_px: float = 90.0,
    interpolation_error_px: float = 1.0,
    max_right_offset_px: float | None = 3.0,
    outlier_window: int = 12,
    outlier_px: float = 3.0,
) -> MatchedPoints:
    """Pair points of two rectified centrelines (tip to end) by sub-pixel row crossings.

    See the module docstring. ``keypoints`` left points evenly spaced along the arc (``"all"``:
    every left sample), or one every ``spacing_px`` when that is given. Points that are neither
    row matched nor within reach of an interpolation are left out.
    """
    L, R = clean_polyline(left), clean_polyline(right)
    if len(L) < 2 or len(R) < 2:
        return _empty()
    arc_left, arc_right = arc_length(L), arc_length(R)
    if spacing_px is not None:
        points, s_left = resample_by_spacing(L, spacing_px)
    elif keypoints == "all":
        points, s_left = L, arc_left
    else:
        points, s_left = resample_by_count(L, int(keypoints))
    total_left, total_right = arc_left[-1], arc_right[-1]

    # Candidate crossings of each left point's row with the right centreline.
    row_idx, x, s_right = row_crossings(R, arc_right, points[:, 1])
    if len(row_idx):
        row_idx, x, s_right = _merge_close_crossings(row_idx, x, s_right, merge_px)
    # A 3D point has the same row in both views, so the row profile y along the thread is the
    # same in both: dy/ds has the same sign at partners and a similar size (the views' arc
    # speeds differ by foreshortening only). A crossing that disagrees is another part of the
    # thread, or noise on a flat stretch.
    left_slope = vertical_slope(L, arc_left, s_left, slope_window_px)[row_idx]
    right_slope = vertical_slope(R, arc_right, s_right, slope_window_px)
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.abs(left_slope / right_slope)
    steep = (np.abs(left_slope) >= horizontal_slope) & (np.abs(right_slope) >= horizontal_slope)
    alike = (left_slope * right_slope > 0) & (ratio <= max_slope_ratio) & (ratio >= 1.0 / max_slope_ratio)
    arc_gap = np.abs(s_right / total_right - s_left[row_idx] / total_left)
    plausible = alike & (arc_gap <= max_arc_gap)
    weak = plausible & ~steep  # grazing crossings: kept aside to refine the interpolation
    weak_crossings = (row_idx[weak], points[row_idx[weak], 0] - x[weak],
                      np.minimum(np.abs(left_slope[weak]), np.abs(right_slope[weak])))
    matched_slope = np.minimum(np.abs(left_slope), np.abs(right_slope))
    usable = steep & plausible
    row_idx, x, s_right, arc_gap = row_idx[usable], x[usable], s_right[usable], arc_gap[usable]
    matched_slope = matched_slope[usable]

    candidate_disparity = points[row_idx, 0] - x
    chain = ordered_chain(
        row_idx, s_left[row_idx], s_right, candidate_disparity, arc_gap,
        max_disparity_step=max_disparity_step_px, max_disparity_slope=max_disparity_slope,
    )
    matched = np.zeros(len(points), dtype=bool)
    disparity = np.full(len(points), np.nan)
    matched[row_idx[chain]] = True
    disparity[row_idx[chain]] = candidate_disparity[chain]
    # a short run of row matches off the thread's disparity (a kink in one view) goes before
    # anything is interpolated from it
    if outlier_window > 0 and matched.sum() > 2 * outlier_window:
        rows = np.flatnonzero(matched)
        off = robust_disparity_outliers(s_left[rows], disparity[rows], outlier_window, outlier_px, second_look=True)
        matched[rows[off]] = False
        disparity[rows[off]] = np.nan

    # The ends pair with each other when their rows agree and their disparity fits the nearest
    # row match (when the tracers stopped at different places, the ends do not correspond).
    if anchor_ends:
        for i, j in ((0, 0), (len(points) - 1, len(R) - 1)):
            if matched[i] or abs(points[i, 1] - R[j, 1]) > end_row_tolerance_px:
                continue
            d_end = points[i, 0] - R[j, 0]  # points[0], points[-1] are the left tip and end
            if matched.any():
                nearest = np.flatnonzero(matched)[np.argmin(np.abs(s_left[matched] - s_left[i]))]
                allowed = max_disparity_step_px + max_disparity_slope * abs(s_left[i] - s_left[nearest])
                if abs(d_end - disparity[nearest]) > allowed:
                    continue
            matched[i], disparity[i] = True, d_end
    known_s, known_d = s_left[matched], disparity[matched]
    if len(known_s) == 0:
        return _empty()

    reachable = (s_left >= known_s[0] - max_extrapolation_px) & (s_left <= known_s[-1] + max_extrapolation_px)
    interpolated = ~matched & reachable
    disparity[interpolated] = _interpolate_disparity(
        s_left[interpolated], known_s, known_d, 3.0 * slope_window_px, max_disparity_slope
    )
    row_noise = _row_noise(s_left[row_idx[chain]], candidate_disparity[chain], matched_slope[chain])
    disparity = _refine_with_weak_crossings(disparity, interpolated, weak_crossings, row_noise, interpolation_error_px)
    if max_right_offset_px is not None and interpolated.any():
        candidates = np.column_stack([points[interpolated, 0] - disparity[interpolated], points[interpolated, 1]])
        seen = near_polyline(candidates, R, max_right_offset_px)
        interpolated[np.flatnonzero(interpolated)[~seen]] = False
    keep = matched | interpolated
    left_out = points[keep]
    right_out = np.column_stack([left_out[:, 0] - disparity[keep], left_out[:, 1]])
    return MatchedPoints(left_out, right_out, interpolated[keep])


class InterpolatedParams(Params):
    keypoints: Annotated[int, Field(ge=2)] | Literal["all"] = Field(
        "all", description="left points to match, evenly spaced along the arc (at least 2), or 'all': every left centreline sample"
    )
    spacing_px: float | None = Field(
        None, gt=0, le=1000, description="if set, one left point every this many pixels along the arc (overrides keypoints)"
    )
    horizontal_slope: float = Field(
        0.2, ge=0, lt=1, description="|dy/ds| below which the thread counts as running along the rows: no row match there, the disparity is interpolated along the arc"
    )
    slope_window_px: float = Field(
        6.0, gt=0, le=50, description="half-length of the chord (pixels of arc) that measures the local slope"
    )
    max_slope_ratio: float = Field(
        3.0, ge=1, description="a crossing pairs only if the two views' dy/ds have the same sign and differ by at most this factor"
    )
    merge_px: float = Field(
        2.0, ge=0, le=50, description="crossings of one row closer than this along the right arc count as one (jagged centrelines)"
    )
    max_arc_gap: float = Field(
        0.5, gt=0, le=1, description="largest difference in relative arc position (0 tip, 1 end) between a left point and its candidate"
    )
    max_disparity_step_px: float = Field(
        3.0, gt=0, description="consecutive matches may differ in disparity by this much plus max_disparity_slope per pixel of arc between them"
    )
    max_disparity_slope: float = Field(
        1.0, ge=0, description="the largest rate of change of disparity along the left arc (px per px); 1 allows a thread about 73 degrees out of the image plane at b/Z = 0.3"
    )
    anchor_ends: bool = Field(True, description="pair the tips and the ends with each other when their rows agree")
    end_row_tolerance_px: float = Field(
        3.0, ge=0, description="the ends pair only if their rows differ by at most this"
    )
    interpolation_error_px: float = Field(
        1.0, gt=0, description="the typical error of an interpolated disparity (px): how far grazing row crossings may pull it, against their own noise"
    )
    max_extrapolation_px: float = Field(
        90.0, ge=0, description="interpolated disparities reach at most this far (arc pixels) beyond the first and last known ones (a thread that ends along the rows has no row match over its last tens of px; 90, measured on the tuning scenes: 30 dropped 55 px of a sound end there; max_right_offset_px keeps an overshoot of one view out)"
    )
    max_right_offset_px: float | None = Field(
        3.0, gt=0, description="an interpolated disparity must put its right point within this many px of the right centreline (a left trace that runs on past the right one's end has no partner there); None: not checked"
    )
    outlier_window: int = Field(
        12, ge=0, le=100, description="a row match is compared with the Theil-Sen line through this many row matches on either side (0: no test)"
    )
    outlier_px: float = Field(
        3.0, gt=0, description="a row match whose disparity lies farther than this (px) from that line is dropped before the interpolation"
    )
    photometric: bool = Field(
        False, description="then measure the disparity along the thread by comparing the two rectified images (`photometric.refine_disparity`), so the right view's tracing error does not enter it; off: the row crossings' disparity"
    )
    photometric_along_px: float = Field(6.0, gt=0, le=50, description="with photometric: the compared patch reaches this far (px) either way along the thread")
    photometric_across_px: float = Field(4.0, gt=0, le=50, description="with photometric: and this far either way across it (the thread's half-width and a margin)")
    photometric_search_px: float = Field(3.0, gt=0, le=50, description="with photometric: the disparity is searched within this many px of the row crossings'")
    photometric_wide_search_px: float | None = Field(None, gt=0, le=50, description="with photometric: the search also reaches this many px, and a minimum there (inside the search) whose difference is at most photometric_wide_ratio times the least within photometric_search_px replaces it: one view's trace swung off the thread, so the row crossings' disparity is farther off (`refine_disparity`); None: not")
    photometric_wide_ratio: float = Field(0.4, gt=0, lt=1, description="with photometric_wide_search_px: how much deeper (as a ratio of differences) the wide minimum must be (0.3 and 0.4 measured alike on the tuning scenes, 0.5 and 0.6 worse)")
    photometric_end: bool = Field(False, description="with photometric: where the thread's last 20 px run along the rows, the far end's disparity is measured from the images (`photometric.measure_end`: a patch round the left end, where the line stops, matched along the row) instead of pairing the two views' traced ends, whose errors along the thread would become disparity; the stretch before it is then interpolated and measured as one between measured points (photometric_refill, photometric_rows)")
    photometric_path: bool = Field(False, description="with photometric: where a strip no longer matches the right image at the measured disparity (0.6 and 4x the median difference), the disparity along the left centreline round it is found as one path through the strips' differences at every disparity (`photometric.repair_disparity`, `disparity_path`: the right centreline only bounds the search) and taken over whole stretches where it parts from the measured one by more than photometric_path_px, matches clearly better (photometric_path_ratio, photometric_path_max_cost) and changes gradually (`adopt_path`): the right trace wandered off the thread there, so its row crossings are far off")
    photometric_path_px: float = Field(2.0, gt=0, le=50, description="with photometric_path: the path's disparity replaces the measured one only where they differ by more than this (px)")
    photometric_path_ratio: float = Field(0.8, gt=0, le=1, description="with photometric_path: and where its difference is at most this fraction of the measured disparity's")
    photometric_path_max_cost: float = Field(0.6, gt=0, description="with photometric_path: and where the path's normalised difference is at most this (the strips match; unrelated ones differ by about 1 to 2)")
    photometric_path_rows_ratio: float | None = Field(0.5, gt=0, le=1, description="with photometric_path: a stretch that runs along the rows all through (fewer than two samples where |dy/ds| reaches photometric_min_slope) is taken where the path's mean difference over it is at most this fraction of the measured disparity's (stricter than photometric_path_ratio: there a shift mostly slides the strip along the thread), unless it spans the whole stretch looked at; None: such stretches are left as measured")
    photometric_path_change: float = Field(0.15, gt=0, le=10, description="with photometric_path: the path's cost per pixel of disparity change between neighbours 2 px apart, against normalised differences (0 alike, about 1 unrelated); it keeps the path from wandering where the strips see no thread")
    photometric_refill: bool = Field(True, description="with photometric: across a stretch along the rows (no measurement) the disparity is interpolated anew from the measured ones on either side (`refill_gaps`), not the row matches' interpolation shifted by the correction at its edges")
    photometric_min_slope: float = Field(0.3, ge=0, lt=1, description="with photometric: measured only where the thread's |dy/ds| reaches this (along the rows a row shift slides the patch along the thread); elsewhere the correction is interpolated")
    photometric_rows: bool = Field(False, description="with photometric: then measure the stretches along the rows that its patches could not (|dy/ds| below photometric_min_slope) with longer patches bent with the thread, which line up its gentle bends and its grain (`photometric.refine_along_rows`)")
    photometric_rows_along_px: float = Field(10.0, gt=0, le=50, description="with photometric_rows: the bent patch reaches this far (px) either way along the thread")
    photometric_rows_iterations: int = Field(3, ge=1, le=10, description="with photometric_rows: searches, each from the last one's disparity")
    photometric_rows_search_px: float = Field(6.0, gt=0, le=50, description="with photometric_rows: each search reaches this far (px) either way")
    photometric_rows_min_contrast: float = Field(15.0, gt=1, description="with photometric_rows: a shift counts only where the worst shift's difference is at least this many times the best's (a patch with something to line up)")


class Interpolated(Matcher):
    """Sub-pixel row crossings, ordered along the thread, with disparity interpolated where the thread runs along the rows."""

    name = "interpolated"
    Params = InterpolatedParams
    inputs = {
        **Matcher.inputs,
        "image": Input(IMAGE, "input.image", "both rectified images (for photometric)", optional=True),
    }

    def run(self, inputs: dict[str, Any], ctx: StageContext) -> dict[str, Any]:
        centerline = inputs["centerline"]
        p = self.params
        result = match_interpolated(
            centerline["left"], centerline["right"],
            keypoints=p.keypoints, spacing_px=p.spacing_px, horizontal_slope=p.horizontal_slope,
            slope_window_px=p.slope_window_px, max_slope_ratio=p.max_slope_ratio, merge_px=p.merge_px, max_arc_gap=p.max_arc_gap,
            max_disparity_step_px=p.max_disparity_step_px, max_disparity_slope=p.max_disparity_slope,
            anchor_ends=p.anchor_ends, end_row_tolerance_px=p.end_row_tolerance_px,
            max_extrapolation_px=p.max_extrapolation_px, interpolation_error_px=p.interpolation_error_px,
            max_right_offset_px=p.max_right_offset_px, outlier_window=p.outlier_window, outlier_px=p.outlier_px,
        )
        if len(result.left) < 2:
            raise ReconstructionError(
                f"only {len(result.left)} point pair(s) found between the left and right centrelines (need 2)",
                stage=ctx.stage,
            )
        ctx.log("interpolated", result.left[result.interpolated])
        right = result.right
        if p.photometric:
            images = inputs.get("image")
            if not images:
                raise ReconstructionError("photometric refinement needs both rectified images (input 'image')", stage=ctx.stage)
            disparity, measured = refine_disparity(
                images["left"], images["right"], result.left, result.left[:, 0] - result.right[:, 0],
                along_px=p.photometric_along_px, across_px=p.photometric_across_px,
                search_px=p.photometric_search_px, min_slope=p.photometric_min_slope,
                wide_search_px=p.photometric_wide_search_px, wide_ratio=p.photometric_wide_ratio,
            )
            if p.photometric_end:
                disparity, measured = measure_end(images["left"], images["right"], result.left, disparity, measured)
            if p.photometric_refill:
                disparity = refill_gaps(result.left, disparity, measured, 3.0 * p.slope_window_px, p.max_disparity_slope)
            if p.photometric_rows:
                disparity, looked = refine_along_rows(
                    images["left"], images["right"], result.left, disparity, measured,
                    along_px=p.photometric_rows_along_px, across_px=p.photometric_across_px,
                    min_contrast=p.photometric_rows_min_contrast, search_px=p.photometric_rows_search_px,
                    iterations=p.photometric_rows_iterations,
                )
                ctx.log("photometric_rows", result.left[looked])
            if p.photometric_path:
                disparity, adopted = repair_disparity(
                    images["left"], images["right"], result.left, disparity,
                    along_px=p.photometric_along_px, across_px=p.photometric_across_px, change_cost=p.photometric_path_change,
                    min_px=p.photometric_path_px, ratio=p.photometric_path_ratio, max_cost=p.photometric_path_max_cost,
                    min_slope=p.photometric_min_slope, rows_ratio=p.photometric_path_rows_ratio,
                )
                ctx.log("photometric_path", result.left[adopted])
            right = np.column_stack([result.left[:, 0] - disparity, result.left[:, 1]])
            ctx.log("photometric", result.left[measured])
        return {"left": result.left, "right": right}


@hookimpl
def suturekit_register_plugins(register) -> None:
    register(Interpolated)
