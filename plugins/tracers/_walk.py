"""Walks over an arrival-time map: the paper's minimal-increase steps with a frozen set (eq. 22,
Fig. 4-5) and a plain discrete steepest descent.

Points are integer pixels (x, y), x the column and y the row. Pixels whose arrival time is not
finite (the front never got there, or early stopping left them out) are never stepped on. The
loops run over the steps of the path (a few thousand at most), never over the image, and are the
solver extension's (``_fmm.front_walk``, ``_fmm.ring_walk``, ``_fmm.descent_walk``): the rules
below step for step, on the map as float64, with the GIL released (the other view traces
meanwhile); tests/plugins/tracers/test_walk_native.py holds them as plain Python loops.

The paper's walk steps to one of the 8 neighbours and then freezes that 3x3 neighbourhood. The
walks here take a ``step`` radius r: the candidates are the pixels on the square ring at
(Chebyshev) distance r and the whole (2r+1)² square is frozen after the step, so r = 1 is exactly
the paper's rule. A thread several pixels wide is a band of nearly equally quick pixels in which
the 1-pixel walk can step sideways along its own iso-time lines, circle the tip and wall itself
in; with r just over the band's half-width the ring meets the band only ahead and behind, and
the walk has to follow the thread.
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from ..solvers import _fmm

# (dx, dy) of the 8 neighbours, and the length of each step (for the steepest descent).
_OFFSETS = ((1, 0), (1, 1), (0, 1), (-1, 1), (-1, 0), (-1, -1), (0, -1), (1, -1))
_STEP_LENGTH = tuple(float(np.hypot(dx, dy)) for dx, dy in _OFFSETS)


def pixel_of(point: np.ndarray | tuple[float, float], shape: tuple[int, int]) -> tuple[int, int]:
    """The integer pixel (x, y) nearest to a sub-pixel point; ValueError if outside the image."""
    x, y = (float(v) for v in np.asarray(point, dtype=np.float64).reshape(2))
    if not (np.isfinite(x) and np.isfinite(y)):
        raise ValueError(f"point ({x}, {y}) is not finite")
    ix, iy = int(np.floor(x + 0.5)), int(np.floor(y + 0.5))
    h, w = shape
    if not (0 <= ix < w and 0 <= iy < h):
        raise ValueError(f"point ({x:.1f}, {y:.1f}) lies outside the {w}x{h} image")
    return ix, iy


@lru_cache(maxsize=32)
def ring_offsets(radius: int) -> tuple[tuple[int, int], ...]:
    """(dx, dy) of the square ring at Chebyshev distance ``radius``, going round from +x."""
    if radius < 1:
        raise ValueError(f"step radius must be at least 1, got {radius}")
    ring = [
        (dx, dy)
        for dy in range(-radius, radius + 1)
        for dx in range(-radius, radius + 1)
        if max(abs(dx), abs(dy)) == radius
    ]
    ring.sort(key=lambda d: np.arctan2(d[1], d[0]) % (2 * np.pi))
    return tuple(ring)


@lru_cache(maxsize=32)
def _ring_array(radius: int) -> np.ndarray:
    """`ring_offsets` as a (K, 2) int64 array (for the extension's walk)."""
    array = np.array(ring_offsets(radius), dtype=np.int64).reshape(-1, 2)
    array.setflags(write=False)
    return array


@lru_cache(maxsize=32)
def _ring_arrays(radius: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The ring's dx, dy and unit directions as arrays (the front walk's straightness term)."""
    ring = np.array(ring_offsets(radius), dtype=np.int64)
    length = np.hypot(ring[:, 0], ring[:, 1])
    return ring[:, 0], ring[:, 1], ring[:, 0] / length, ring[:, 1] / length


def line_runs(starts: np.ndarray, stops: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The straight 8-connected pixel runs from each start to its stop ((K, 2) int pixels), all
    at once: (K, M + 1, 2) int64 pixels, run k's n_k + 1 pixels first (start to stop, n_k the
    larger of |dx| and |dy|) and its stop repeated after them, and the steps n (K,)."""
    starts = np.asarray(starts, dtype=np.int64).reshape(-1, 2)
    delta = np.asarray(stops, dtype=np.int64).reshape(-1, 2) - starts
    steps = np.abs(delta).max(axis=1) if len(delta) else np.zeros(0, np.int64)
    n = np.maximum(steps, 1)
    k = np.minimum(np.arange(int(steps.max(initial=0)) + 1)[None, :], n[:, None])
    t = k / n[:, None]
    pixels = np.floor(starts[:, None, :] + t[..., None] * delta[:, None, :] + 0.5).astype(np.int64)
    return pixels, steps


def join_pixels(points: np.ndarray) -> np.ndarray:
    """Join consecutive pixels with straight 8-connected runs (`line_runs`), so steps longer than
    one pixel become a connected pixel path. (N, 2) int → (M, 2) int64."""
    points = np.asarray(points, dtype=np.int64).reshape(-1, 2)
    if len(points) < 2:
        return points.copy()
    pixels, steps = line_runs(points[:-1], points[1:])
    keep = (np.arange(1, pixels.shape[1])[None, :] <= steps[:, None])  # each run without its start
    return np.concatenate([points[:1], pixels[:, 1:][keep]])


# the extension's codes for why the front walk stopped
_FRONT_REASONS = ("max-steps", "turning", "left-thread", "dead-end")


@dataclass(frozen=True)
class FrontPropagation:
    """The result of `front_propagation`.

    ``path``: (N, 2) int64 pixels (x, y) of the walk, the tip first (consecutive points ``step``
    apart). ``turning_index``: the index in ``path`` of the turning point p_turn. ``reason``: why
    the walk stopped — ``"turning"`` (the χ criterion of Fig. 5), ``"left-thread"`` (it went more
    than ``max_off_thread`` steps in a row off the thread mask; the turning point is then the last
    point on the thread), ``"dead-end"`` (no finite, non-frozen candidate) or ``"max-steps"``.
    """

    path: np.ndarray
    turning_index: int
    reason: str
    ridge_level: float = float("nan")

    @property
    def turning_point(self) -> np.ndarray:
        """p_turn as (x, y) float64."""
        return self.path[self.turning_index].astype(np.float64)


def front_propagation(
    time: np.ndarray,
    tip: np.ndarray | tuple[float, float],
    chi: int = 10,
    *,
    step: int = 1,
    thread: np.ndarray | None = None,
    max_off_thread: int = 8,
    response: np.ndarray | None = None,
    tie: float = 0.0,
    on_level: float = 0.0,
    first: tuple[int, int] | None = None,
    straightness: float = 0.0,
    max_steps: int | None = None,
) -> FrontPropagation:
    """Front propagation from the tip with the growing frozen set (Section IV-C, eq. 22, Fig. 4-5).

    From p_{k-1}, the next contour point p_k is the pixel with the smallest arrival time M among the
    candidates N_{k-1} (the 8 neighbours for ``step`` = 1, else the ring at distance ``step``) that
    are not in the frozen set F_{k-1} (eq. 22, the minimal-increase principle). After the step
    p_{k-1}'s neighbourhood (p_k and the remaining candidates, and for ``step`` > 1 the square they
    enclose) joins the frozen set, so the walk never falls back onto pixels it passed beside (the
    zig-zag trap of Fig. 4).

    Stop criterion (Fig. 5, Algorithm 2 lines 9-11): when ``chi`` members of the path so far have
    arrival times strictly larger than the current point's, the walk has gone round the far end
    and is coming back down; the current point is the turning point p_turn.

    ``thread`` (optional bool mask, e.g. the filter's mask slightly dilated) adds a second stop that
    the paper's boundary potential does not need but a ridge potential does: a centreline front
    does not turn round the far end, the walk leaves the thread there and climbs on into the
    background. After more than ``max_off_thread`` consecutive steps off ``thread`` it stops, and
    the last point on the thread is the turning point.

    ``response`` with ``tie`` > 0 breaks near-ties of eq. 22 by the filter response: candidates
    whose arrival time exceeds the current point's by at most ``tie`` times a typical step's
    increase (the median of the walk's last increases) are equally quick, and the one on the strongest ridge
    wins. Where the potential saturates over the whole thread (a capped
    potential, or a wide thread) the arrival map alone cannot tell the centreline from the
    thread's flanks, nor the thread from a fainter line crossing it; the response can.
    """
    time = np.asarray(time)
    if time.ndim != 2:
        raise ValueError(f"time must be a 2-D map, got shape {time.shape}")
    if chi < 1:
        raise ValueError(f"chi must be at least 1, got {chi}")
    h, w = time.shape
    x, y = pixel_of(tip, (h, w))
    if max_steps is None:
        max_steps = 4 * (h + w) + 1000
    dx, dy, ux, uy = _ring_arrays(int(step))
    first_x, first_y = (-1, -1) if first is None else (int(first[0]), int(first[1]))
    # the loop is the extension's (the same steps, without Python's cost per step)
    path, turning, reason_code, level = _fmm.front_walk(
        time, x, y, int(chi), int(step), _ring_array(int(step)), ux, uy,
        None if thread is None else np.asarray(thread, dtype=bool), int(max_off_thread),
        None if response is None else np.asarray(response), float(tie), float(on_level),
        first_x, first_y, float(straightness), int(max_steps),
    )
    reason = _FRONT_REASONS[reason_code]
    return FrontPropagation(path=path, turning_index=int(turning), reason=reason, ridge_level=level)


def ring_branches(
    time: np.ndarray, thread: np.ndarray, tip: tuple[int, int], step: int, max_branches: int = 4
) -> list[tuple[int, int]]:
    """The ways out of the tip: on the ring at distance ``step`` round the tip, each run of
    consecutive ``thread`` pixels with a finite arrival time is one branch; its quickest pixel is
    returned, the quickest branches first."""
    h, w = time.shape
    x, y = tip
    ring = ring_offsets(int(step))
    flags, values = [], []
    for dx, dy in ring:
        nx, ny = x + dx, y + dy
        ok = 0 <= nx < w and 0 <= ny < h and bool(thread[ny, nx]) and np.isfinite(time[ny, nx])
        flags.append(ok)
        values.append(float(time[ny, nx]) if ok else np.inf)
    if not any(flags):
        return []
    if all(flags):
        k = int(np.argmin(values))
        return [(x + ring[k][0], y + ring[k][1])]
    start = flags.index(False)  # walk round from a gap so no run is split in two
    runs, current = [], []
    for i in range(start, start + len(ring)):
        j = i % len(ring)
        if flags[j]:
            current.append(j)
        elif current:
            runs.append(current)
            current = []
    if current:
        runs.append(current)
    picks = [min(run, key=lambda j: values[j]) for run in runs]
    picks.sort(key=lambda j: values[j])
    return [(x + ring[j][0], y + ring[j][1]) for j in picks[:max_branches]]


def back_propagation(
    time: np.ndarray,
    end: np.ndarray | tuple[float, float],
    *,
    step: int = 1,
    max_steps: int | None = None,
    fallback: bool = True,
) -> np.ndarray:
    """Back propagation from the end down to the tip (Section IV-C, Algorithm 2 lines 13-15).

    The same minimal-step rule and frozen set as `front_propagation`, started at the refined end
    p_e, until the source, where the arrival time is 0 (M(p_t) = 0), lies within reach. Returns the
    connected pixel path ordered tip → end, (N, 2) int64 (x, y).

    The frozen set can, on an unlucky map, wall the walk off from the source (a dead end). With
    ``fallback`` the path is then the plain steepest descent (`descent_path`), which always reaches
    the source of an arrival map; without it a ValueError is raised.
    """
    time = np.asarray(time)
    h, w = time.shape
    x, y = pixel_of(end, (h, w))
    if not np.isfinite(time[y, x]):
        raise ValueError(f"the end ({x}, {y}) was never reached by the front")
    if max_steps is None:
        max_steps = 4 * (h + w) + 1000
    # the loop is the extension's (the same steps, without Python's cost per step)
    walk, reached = _fmm.ring_walk(time, x, y, int(step), _ring_array(int(step)), int(max_steps))
    if not reached:
        if not fallback:
            raise ValueError("back propagation did not reach the source (arrival time 0)")
        return descent_path(time, end)
    return join_pixels(walk[::-1])


def descent_path(time: np.ndarray, start: np.ndarray | tuple[float, float]) -> np.ndarray:
    """Discrete steepest descent of the arrival map from ``start`` to the source.

    Each step goes to the 8-neighbour with the steepest fall (M(p) - M(n)) / |p - n|. An arrival
    map (the solution of eq. 12) has no local minimum but the source, so the walk ends there; it
    also stops on any pixel with no lower neighbour. Returns (N, 2) int64 (x, y) ordered source →
    ``start`` (tip → end).
    """
    time = np.asarray(time)
    h, w = time.shape
    x, y = pixel_of(start, (h, w))
    if not np.isfinite(time[y, x]):
        raise ValueError(f"the start ({x}, {y}) was never reached by the front")
    return _fmm.descent_walk(time, x, y)[::-1].copy()  # the loop is the extension's


def arrival_slope(time: np.ndarray, xs: np.ndarray, ys: np.ndarray, *, native: bool = True) -> np.ndarray:
    """The upwind slope of the arrival map at the given pixels: the largest fall
    (M(p) - M(q)) / |p - q| to an 8-neighbour q. By the eikonal equation (eq. 12, ‖∇M‖ = P̃)
    this is the potential the front crossed the pixel with, so it tells the thread (quick, small
    slope) from the background and the thread's blurred rim (slow) without the potential image.
    ``native``: the solver extension's loop (`_fmm.arrival_slope`, the same arithmetic: the same
    slopes), else numpy's below.
    """
    time = np.asarray(time, dtype=np.float64)
    h, w = time.shape
    xs = np.asarray(xs, dtype=np.int64)
    ys = np.asarray(ys, dtype=np.int64)
    if native:
        return _fmm.arrival_slope(time, xs.reshape(-1), ys.reshape(-1)).reshape(xs.shape)
    here = time[ys, xs]
    slope = np.zeros(len(xs))
    for (dx, dy), length in zip(_OFFSETS, _STEP_LENGTH):
        nx, ny = xs + dx, ys + dy
        inside = (nx >= 0) & (nx < w) & (ny >= 0) & (ny < h)
        there = np.full(len(xs), np.inf)
        there[inside] = time[ny[inside], nx[inside]]
        with np.errstate(invalid="ignore"):  # inf - inf where neither was reached: masked below
            fall = np.where(np.isfinite(there), (here - there) / length, 0.0)
        slope = np.maximum(slope, fall)
    slope[~np.isfinite(here)] = np.inf
    return slope
