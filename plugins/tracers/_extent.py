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
        near = points[: max(int(reference_px), 3)]
        halfwidth = ridge_halfwidth(near, unit_normals(smooth_polyline(points, 2.0))[: len(near)], response)
    mass, width = response_mass(points, response, 2.0 * halfwidth + 1.0)
    return mass, width, float(halfwidth)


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
