"""Walks over an arrival-time map: the paper's minimal-increase steps with a frozen set (eq. 22,
Fig. 4-5) and a plain discrete steepest descent.

Points are integer pixels (x, y), x the column and y the row. Pixels whose arrival time is not
finite (the front never got there, or early stopping left them out) are never stepped on. The
loops run over the steps of the path (a few thousand at most), never over the image; those of the
back propagation and the steepest descent, run for every candidate end, are the solver extension's
(``_fmm.ring_walk``, ``_fmm.descent_walk``: the same steps, with the GIL released).

The paper's walk steps to one of the 8 neighbours and then freezes that 3x3 neighbourhood. The
walks here take a ``step`` radius r: the candidates are the pixels on the square ring at
(Chebyshev) distance r and the whole (2r+1)² square is frozen after the step, so r = 1 is exactly
the paper's rule. A thread several pixels wide is a band of nearly equally quick pixels in which
the 1-pixel walk can step sideways along its own iso-time lines, circle the tip and wall itself
in; with r just over the band's half-width the ring meets the band only ahead and behind, and
the walk has to follow the thread.
"""
from __future__ import annotations

from bisect import bisect_right, insort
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


def _median(values: list[float]) -> float:
    """The median of a short list (numpy's costs more than the walk step it is used in)."""
    ordered = sorted(values)
    n = len(ordered)
    return ordered[n // 2] if n % 2 else 0.5 * (ordered[n // 2 - 1] + ordered[n // 2])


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


def _quickest_on_ring(
    time: np.ndarray, frozen: np.ndarray, x: int, y: int, ring: tuple[tuple[int, int], ...]
) -> tuple[float, int, int]:
    """eq. 22: the non-frozen ring pixel with the smallest arrival time, (inf, -1, -1) if none."""
    h, w = time.shape
    best, bx, by = np.inf, -1, -1
    for dx, dy in ring:
        nx, ny = x + dx, y + dy
        if 0 <= nx < w and 0 <= ny < h and not frozen[ny, nx]:
            t = time[ny, nx]
            if t < best:  # NaN and inf never win
                best, bx, by = t, nx, ny
    return float(best), bx, by


@lru_cache(maxsize=32)
def _ring_array(radius: int) -> np.ndarray:
    """`ring_offsets` as a (K, 2) int64 array (for the extension's walk)."""
    array = np.array(ring_offsets(radius), dtype=np.int64).reshape(-1, 2)
    array.setflags(write=False)
    return array


@lru_cache(maxsize=32)
def _ring_arrays(radius: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The ring's dx, dy and unit directions as arrays (for the vectorised step)."""
    ring = np.array(ring_offsets(radius), dtype=np.int64)
    length = np.hypot(ring[:, 0], ring[:, 1])
    return ring[:, 0], ring[:, 1], ring[:, 0] / length, ring[:, 1] / length


def _step_on_ring(
    time: np.ndarray,
    frozen: np.ndarray,
    x: int,
    y: int,
    radius: int,
    response: np.ndarray,
    window: float,
    heading: tuple[float, float] | None = None,
    bend_weight: float = 0.0,
) -> tuple[float, int, int]:
    """eq. 22 with ties: among the non-frozen ring pixels whose arrival time exceeds the current
    one (or the smallest, if larger) by at most ``window``, the one with the highest score:
    ``response`` plus ``bend_weight`` times the cosine between the step and ``heading`` (so a
    straight continuation beats a sharp turn). Anchored at the current time, a step along the
    thread (one typical increase) ties with a step sideways along an iso-time line (none)."""
    h, w = time.shape
    dx, dy, ux, uy = _ring_arrays(radius)
    nx, ny = dx + x, dy + y
    inside = (nx >= 0) & (nx < w) & (ny >= 0) & (ny < h)
    if not inside.all():
        nx, ny, ux, uy = nx[inside], ny[inside], ux[inside], uy[inside]
    t = time[ny, nx]
    ok = ~frozen[ny, nx] & (t < np.inf)  # NaN and inf are never candidates
    if not ok.any():
        return np.inf, -1, -1
    best = float(t[ok].min())
    ok &= t <= max(best, float(time[y, x])) + window
    score = response[ny, nx].astype(np.float64)
    if heading is not None and bend_weight > 0:
        score = score + bend_weight * (ux * heading[0] + uy * heading[1])
    k = int(np.argmax(np.where(ok, score, -np.inf)))
    return float(t[k]), int(nx[k]), int(ny[k])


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
    ring = ring_offsets(int(step))
    if max_steps is None:
        max_steps = 4 * (h + w) + 1000
    frozen = np.zeros((h, w), dtype=bool)
    frozen[y, x] = True
    xs, ys = [x], [y]
    sorted_times = [float(time[y, x])]
    last_on_thread, off_run = 0, 0
    reason, turning = "max-steps", None
    ties = response is not None and tie > 0
    increases: list[float] = []  # the walk's recent positive step increases
    use_level = response is not None and on_level > 0
    ridge_values: list[float] = []
    for k in range(max_steps):
        if k == 0 and first is not None:
            bx, by = int(first[0]), int(first[1])
            best = float(time[by, bx])
        elif ties and increases:
            window = tie * _median(increases[-16:])
            heading = None
            if straightness > 0 and len(xs) >= 2:
                back = max(len(xs) - 4, 0)
                hx, hy = x - xs[back], y - ys[back]
                norm = float(np.hypot(hx, hy))
                heading = (hx / norm, hy / norm) if norm > 0 else None
            weight = straightness * (_median(ridge_values[-32:]) if ridge_values else 1.0)
            best, bx, by = _step_on_ring(time, frozen, x, y, int(step), response, window, heading, weight)  # type: ignore[arg-type]
        else:
            best, bx, by = _quickest_on_ring(time, frozen, x, y, ring)
        if best > sorted_times[0] and bx >= 0 and best - float(time[y, x]) > 0:
            increases.append(best - float(time[y, x]))
        frozen[max(y - step, 0) : y + step + 1, max(x - step, 0) : x + step + 1] = True
        if bx < 0:
            reason = "dead-end"
            break
        x, y = bx, by
        xs.append(x)
        ys.append(y)
        larger = len(sorted_times) - bisect_right(sorted_times, best)
        insort(sorted_times, best)
        if larger >= chi:
            reason, turning = "turning", len(xs) - 1
            break
        if thread is not None:
            on = bool(thread[y, x])
            if on and use_level:
                r = float(response[y, x])  # type: ignore[index]
                if ridge_values:
                    on = r >= on_level * _median(ridge_values[-32:])
                if on:
                    ridge_values.append(r)
            if on:
                last_on_thread, off_run = len(xs) - 1, 0
            else:
                off_run += 1
                if off_run > max_off_thread:
                    reason, turning = "left-thread", last_on_thread
                    break
    path = np.column_stack([np.asarray(xs, dtype=np.int64), np.asarray(ys, dtype=np.int64)])
    if turning is None:
        turning = last_on_thread if thread is not None else len(path) - 1
    level = _median(ridge_values[-32:]) if ridge_values else float("nan")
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


def arrival_slope(time: np.ndarray, xs: np.ndarray, ys: np.ndarray) -> np.ndarray:
    """The upwind slope of the arrival map at the given pixels: the largest fall
    (M(p) - M(q)) / |p - q| to an 8-neighbour q. By the eikonal equation (eq. 12, ‖∇M‖ = P̃)
    this is the potential the front crossed the pixel with, so it tells the thread (quick, small
    slope) from the background and the thread's blurred rim (slow) without the potential image.
    """
    time = np.asarray(time, dtype=np.float64)
    h, w = time.shape
    xs = np.asarray(xs, dtype=np.int64)
    ys = np.asarray(ys, dtype=np.int64)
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
