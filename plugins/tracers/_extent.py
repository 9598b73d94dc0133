"""Where the traced thread really ends: the last stretch of the centreline that carries the
thread's amount of response.

Past the thread's far end a traced path can go on along whatever the mask joins to it — a crease
or vessel the end touches, a faint line carrying on, a textured patch. Along the path the response
there is weaker or narrower: the response summed across the path (its "mass", peak times width)
falls to a fraction of the thread's. Along the real threads of the synthetic scenes the mass
stays above 0.4 of its median but for dips that recover (a highlight, a faint stretch), or in
the last few px of a fading end; on the paths that ran off the end onto clutter it fell to
0.02-0.25 of it and stayed there (both benchmark seed sets). So the thread ends where the mass
falls below ``level`` times its median along the path and does not come back up for a
sustained stretch.

Polylines are (N, 2) float64 (x, y) pixels, sampled about 1 px apart, ordered tip → end.
"""
from __future__ import annotations

import numpy as np

from ._centerline import ridge_halfwidth, sample_cubic, smooth_polyline, unit_normals


def response_mass(
    points: np.ndarray, response: np.ndarray, reach: float, step: float = 0.5
) -> tuple[np.ndarray, np.ndarray]:
    """The response summed across the polyline at each point — the integral of max(T, 0) along
    the normal over [-reach, reach] (px), T the filter response (eq. 8) — and the response's
    width there: the length of the run through the point, along the normal within twice the
    reach, that stays at or above half the profile's peak near the point."""
    points = np.asarray(points, dtype=np.float64)
    if len(points) == 0:
        return np.zeros(0), np.zeros(0)
    normals = unit_normals(smooth_polyline(points, 2.0))
    offsets = np.arange(-2 * reach, 2 * reach + step / 2, step)
    profile = sample_cubic(response, points[:, None, :] + offsets[None, :, None] * normals[:, None, :])
    profile = np.clip(profile.astype(np.float64), 0.0, None)
    inner = np.abs(offsets) <= reach
    mass = profile[:, inner].sum(axis=1) * step
    middle = len(offsets) // 2
    near = np.abs(offsets) <= max(reach / 2, 1.0)
    peak = profile[:, near].max(axis=1, keepdims=True)
    above = profile >= 0.5 * np.maximum(peak, 1e-12)
    # the run of `above` through the middle: to the first gap on either side
    right = np.argmin(np.concatenate([above[:, middle:], np.zeros((len(points), 1), bool)], axis=1), axis=1)
    left = np.argmin(np.concatenate([above[:, middle::-1], np.zeros((len(points), 1), bool)], axis=1), axis=1)
    width = (left + right) * step
    return mass, width


def thread_profile(
    centerline: np.ndarray, response: np.ndarray, *, halfwidth: float | None = None, reference_px: float = 100.0
) -> tuple[np.ndarray, np.ndarray, float]:
    """The response mass and width along a centreline (`response_mass` over twice the thread's
    response half-width plus 1 px each side) and that half-width (measured over the first
    ``reference_px`` unless given)."""
    points = np.asarray(centerline, dtype=np.float64)
    if halfwidth is None:
        halfwidth = thread_halfwidth(points, response, reference_px)
    mass, width = response_mass(points, response, 2.0 * halfwidth + 1.0)
    return mass, width, float(halfwidth)


def thread_halfwidth(centerline: np.ndarray, response: np.ndarray, reference_px: float = 100.0) -> float:
    """The response's half-width across the thread (`ridge_halfwidth`) over the first
    ``reference_px`` points of a centreline sampled about 1 px apart."""
    points = np.asarray(centerline, dtype=np.float64)
    near = points[: max(int(reference_px), 3)]
    return ridge_halfwidth(near, unit_normals(smooth_polyline(points, 2.0))[: len(near)], response)


def thread_extent(
    centerline: np.ndarray,
    response: np.ndarray,
    *,
    level: float = 0.4,
    run_px: int = 4,
    reference_px: float = 100.0,
    typical: float | None = None,
    halfwidth: float | None = None,
    max_widening: float = 0.0,
    fade: float = 0.0,
) -> int:
    """The index of the last centreline point that still belongs to the thread.

    The mass (`thread_profile`) is compared with ``level`` times ``typical``, by default its
    median along the whole centreline; the thread ends at the end of the last run of at least
    ``run_px`` consecutive points at or above it (so a lone bright speck further on does not
    count). With ``max_widening`` > 0 a point also has to be at most that many times as wide as
    the thread (its median width along the centreline; a blob, a puncture or a patch past the
    end is wider). With ``fade`` > 0 the thread then goes on while each point's mass is at least
    ``fade`` times the median over the ``2·run_px`` points before it: a gradual fade, not a step
    down. ``level`` 0 keeps the whole centreline.
    """
    points = np.asarray(centerline, dtype=np.float64)
    last = len(points) - 1
    if level <= 0 or len(points) < 2 * run_px:
        return last
    mass, width, halfwidth = thread_profile(points, response, halfwidth=halfwidth, reference_px=reference_px)
    if typical is None:
        typical = float(np.median(mass))
    if typical <= 0:
        return last
    above = mass >= level * typical
    if max_widening > 0:
        above &= width <= max_widening * max(float(np.median(width)), 2.0 * halfwidth, 1.0)
    # the end of each run of `above`, and its length
    edges = np.flatnonzero(np.diff(np.concatenate([[0], above.astype(np.int8), [0]])))
    starts, stops = edges[::2], edges[1::2]
    long_runs = np.flatnonzero(stops - starts >= run_px)
    if len(long_runs) == 0:
        return last
    end = int(stops[long_runs[-1]] - 1)
    # a thread that fades out gradually (light falling off) is still thread: carry on while
    # the mass stays within `fade` of what it was a few px before; clutter past the end is a step
    lag = 2 * run_px
    while fade > 0 and end < last and mass[end + 1] >= fade * float(np.median(mass[max(end + 1 - lag, 0) : end + 1])):
        end += 1
    return end


# ------------------------------------------------------------------ appearance along the thread
# The filter response cannot tell the thread from a faint line carrying on past its end (a crease,
# a fibre, the puncture's dark halo): Frangi's vesselness saturates, so a line of a third of the
# thread's contrast answers about as strongly. The image can: the thread's colour against its
# background stays much the same along it, and past the end it drops to a fraction and stays
# there.


def contrast_along(points: np.ndarray, image: np.ndarray, halfwidth: float, step: float = 0.5, *, sides: bool = False) -> np.ndarray:
    """The image's contrast at each polyline point (N, C): its colour on the axis (the mean over
    |offset| ≤ 0.5 px along the normal) less the local background's (the mean of two bands along
    the normal, from 2·``halfwidth`` + 2 to 2·``halfwidth`` + 6 px out on either side). A grey
    image gives one channel. With ``sides``, the contrast against each band on its own
    (N, 2, C): a line stands out from both, the edge of a region from one only."""
    both, each = _contrasts(points, image, halfwidth, step, sides=sides)
    return each if sides else both


def _contrasts(points: np.ndarray, image: np.ndarray, halfwidth: float, step: float = 0.5, *,
               sides: bool = False) -> tuple[np.ndarray, np.ndarray | None]:
    """`contrast_along` from one sampling of the profiles across the thread: the contrast against
    both bands (N, C) and, with ``sides``, against each (N, 2, C; else None)."""
    points = np.asarray(points, dtype=np.float64)
    image = np.asarray(image, dtype=np.float32)
    if image.ndim == 2:
        image = image[..., None]
    if len(points) == 0:
        empty = np.zeros((0, image.shape[2]))
        return empty, (np.zeros((0, 2, image.shape[2])) if sides else None)
    normals = unit_normals(smooth_polyline(points, 2.0)) if len(points) > 1 else np.array([[0.0, 1.0]])
    inner = 2.0 * halfwidth + 2.0
    offsets = np.arange(-(inner + 4.0), inner + 4.0 + step / 2, step)
    core = np.abs(offsets) <= 0.5
    band = np.abs(offsets) >= inner
    profile = sample_cubic(image, points[:, None, :] + offsets[None, :, None] * normals[:, None, :])
    profile = profile.reshape(len(points), len(offsets), -1).astype(np.float64)
    axis = profile[:, core].mean(axis=1)
    both = axis - profile[:, band].mean(axis=1)
    if not sides:
        return both, None
    return both, np.stack([axis - profile[:, offsets <= -inner].mean(axis=1), axis - profile[:, offsets >= inner].mean(axis=1)], axis=1)


def appearance_run(
    centerline: np.ndarray,
    image: np.ndarray,
    *,
    halfwidth: float,
    level: float = 0.6,
    run_px: int = 6,
    before_px: int = 20,
    min_before: float = 0.85,
    min_consistency: float = 0.85,
    reference: float = 0.8,
    two_sided: bool = False,
    deep_level: float | None = None,
    step: float | None = None,
    step_px: int = 15,
) -> tuple[int, bool] | None:
    """(the index of the last centreline point before a final stretch that no longer looks like
    the thread, whether that stretch is a deep run: see ``deep_level``), or None when the
    centreline ends on thread.

    The contrast (`contrast_along`) is projected on the thread's own (the median contrast over
    the first ``reference`` of the points), 1 where it matches. The thread ends before the last
    run of points below ``level`` when that run reaches the centreline's end, is at least
    ``run_px`` long, and follows a stretch of ``before_px`` points whose median is at least
    ``min_before`` (a step down from the thread's contrast, not a thread that fades). A thread
    whose contrast is not one colour direction along it (fewer than ``min_consistency`` of its
    reference points within 37° of it: a dark scene, a thread over changing ground) is left
    alone. With ``two_sided`` the final run is of points whose lesser match against each side's
    band alone (`contrast_along` with ``sides``) is below ``level``: a trace that ran on along
    the edge of a fat band or a highlight matches the thread's contrast from one side only (on
    the side of the band it does not stand out at all), where the two bands' mean may still
    match by half; the stretch before it is weighed on both bands together as without. With
    ``deep_level`` a final run at least ``before_px`` long whose median match (both bands) is at
    most that needs no such stretch before it: a thread that fades into the tissue keeps some
    of its own contrast, a trace that ran on over ground of another colour none or the opposite,
    and a thread whose contrast varies along it (a dim scene) may fade a little before its end."""
    points = np.asarray(centerline, dtype=np.float64)
    n = len(points)
    if level <= 0 or n < run_px + before_px:
        return None
    contrast, each = _contrasts(points, image, halfwidth, sides=two_sided)
    head = contrast[: max(int(reference * n), 1)]
    typical = np.median(head, axis=0)
    norm2 = float(typical @ typical)
    if norm2 <= 1e-9:
        return None
    lengths = np.linalg.norm(head, axis=1) * np.sqrt(norm2)
    cosine = head @ typical / np.maximum(lengths, 1e-12)
    if float(np.mean(cosine > 0.8)) < min_consistency:
        return None
    match = contrast @ typical / norm2
    low = match < level
    if each is not None:
        # against each side's band on its own: the edge of a region (a fat band, a highlight)
        # that a trace ran on along matches the thread's contrast on one side only (the stretch
        # before it is still weighed on both bands: a thread may pass a highlight on one side)
        low = np.min(each @ typical / norm2, axis=1) < level
    start = n
    while start > 0 and low[start - 1]:
        start -= 1
    if n - start >= run_px and start >= before_px:
        deep = deep_level is not None and n - start >= before_px and float(np.median(match[start:])) <= deep_level
        if deep or float(np.median(match[start - before_px : start])) >= min_before:
            return start - 1, deep
    # no run below the level: perhaps a gap before a fainter line
    return _step_down(match, step, step_px, before_px, min_before) if step is not None else None


def _step_down(match: np.ndarray, step: float, step_px: int, before_px: int, min_before: float,
               dip: float = 0.5, max_share: float = 0.25, max_unsteady: float = 0.2) -> tuple[int, bool] | None:
    """The end before a gap and a final stretch that looks like another line, fainter than the
    thread (a clutter stroke touching its end): the earliest point g where the match dips to at
    most ``dip`` (within 2 px), the ``before_px`` points before the dip match the thread (median
    at least ``min_before``), and the points after it, at least ``step_px`` and at most
    ``max_share`` of the centreline, match at least ``dip`` at the median but at most ``step``
    times the stretch before for three quarters of them, while at most ``max_unsteady`` of the
    points before the dip match that little (a thread whose own contrast swings as much, a dim
    one fading towards its end, is left alone). Returns (the last point before the dip, False),
    or None."""
    n = len(match)
    lo, hi = before_px + 2, n - step_px - 2
    if hi <= lo:
        return None
    # the points whose 5-point window (2 either side) dips: the only candidates
    windows = np.lib.stride_tricks.sliding_window_view(match, 5)[lo - 2 : hi - 2]
    for g in lo + np.flatnonzero(windows.min(axis=1) <= dip):
        g = int(g)
        after = match[g + 3 :]
        if len(after) > max_share * n:
            continue
        before = float(np.median(match[g - 2 - before_px : g - 2]))
        if before < min_before or float(np.median(after)) < dip or float(np.percentile(after, 75)) > step * before:
            continue
        if float(np.mean(match[: g - 2] < step * before)) > max_unsteady:
            continue  # the thread's own contrast swings as much: a dim thread fading, not another line
        last = g - 2
        while last > 0 and match[last] < 0.5 * (before + dip):
            last -= 1
        return last, False
    return None


def appearance_extent(centerline: np.ndarray, image: np.ndarray, **kwargs) -> int | None:
    """The index of the last centreline point before a final stretch that no longer looks like
    the thread, or None when the centreline ends on thread (`appearance_run` without saying
    whether the run was a deep one)."""
    run = appearance_run(centerline, image, **kwargs)
    return None if run is None else run[0]
