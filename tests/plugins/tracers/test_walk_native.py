"""The extension's walk loops (`_fmm.front_walk`, `_fmm.ring_walk`, `_fmm.descent_walk`) take
exactly the steps of the Python rules they replaced (restated here as plain loops): ties, NaN,
inf, map edges and strided maps included."""
from __future__ import annotations

from bisect import bisect_right, insort

import numpy as np
import pytest
from helpers.tracing import grid_arrival
from suturekit.plugins.solvers import _fmm
from suturekit.plugins.tracers import back_propagation, descent_path, front_propagation
from suturekit.plugins.tracers._walk import (
    _OFFSETS,
    _STEP_LENGTH,
    _ring_array,
    _ring_arrays,
    ring_offsets,
)


def median(values):
    ordered = sorted(values)
    n = len(ordered)
    return ordered[n // 2] if n % 2 else 0.5 * (ordered[n // 2 - 1] + ordered[n // 2])


def quickest_on_ring(time, frozen, x, y, ring):
    """eq. 22: the non-frozen ring pixel with the smallest arrival time, (inf, -1, -1) if none."""
    h, w = time.shape
    best, bx, by = np.inf, -1, -1
    for dx, dy in ring:
        nx, ny = x + dx, y + dy
        if 0 <= nx < w and 0 <= ny < h and not frozen[ny, nx]:
            t = time[ny, nx]
            if t < best:
                best, bx, by = t, nx, ny
    return float(best), bx, by


def step_on_ring(time, frozen, x, y, radius, response, window, heading, bend_weight):
    """eq. 22 with ties, vectorised, as the front walk took it in Python."""
    h, w = time.shape
    dx, dy, ux, uy = _ring_arrays(radius)
    nx, ny = dx + x, dy + y
    inside = (nx >= 0) & (nx < w) & (ny >= 0) & (ny < h)
    if not inside.all():
        nx, ny, ux, uy = nx[inside], ny[inside], ux[inside], uy[inside]
    t = time[ny, nx]
    ok = ~frozen[ny, nx] & (t < np.inf)
    if not ok.any():
        return np.inf, -1, -1
    best = float(t[ok].min())
    ok &= t <= max(best, float(time[y, x])) + window
    score = response[ny, nx].astype(np.float64)
    if heading is not None and bend_weight > 0:
        score = score + bend_weight * (ux * heading[0] + uy * heading[1])
    k = int(np.argmax(np.where(ok, score, -np.inf)))
    return float(t[k]), int(nx[k]), int(ny[k])


def python_front_walk(time, x, y, chi, step, thread, max_off_thread, response, tie, on_level, first, straightness, max_steps):
    """Front propagation's loop as `front_propagation` ran it in Python."""
    h, w = time.shape
    ring = ring_offsets(step)
    frozen = np.zeros((h, w), dtype=bool)
    frozen[y, x] = True
    xs, ys = [x], [y]
    sorted_times = [float(time[y, x])]
    last_on_thread, off_run = 0, 0
    reason, turning = "max-steps", None
    ties = response is not None and tie > 0
    increases, ridge_values = [], []
    use_level = response is not None and on_level > 0
    for k in range(max_steps):
        if k == 0 and first is not None:
            bx, by = first
            best = float(time[by, bx])
        elif ties and increases:
            window = tie * median(increases[-16:])
            heading = None
            if straightness > 0 and len(xs) >= 2:
                back = max(len(xs) - 4, 0)
                hx, hy = x - xs[back], y - ys[back]
                norm = float(np.hypot(hx, hy))
                heading = (hx / norm, hy / norm) if norm > 0 else None
            weight = straightness * (median(ridge_values[-32:]) if ridge_values else 1.0)
            best, bx, by = step_on_ring(time, frozen, x, y, step, response, window, heading, weight)
        else:
            best, bx, by = quickest_on_ring(time, frozen, x, y, ring)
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
                r = float(response[y, x])
                if ridge_values:
                    on = r >= on_level * median(ridge_values[-32:])
                if on:
                    ridge_values.append(r)
            if on:
                last_on_thread, off_run = len(xs) - 1, 0
            else:
                off_run += 1
                if off_run > max_off_thread:
                    reason, turning = "left-thread", last_on_thread
                    break
    if turning is None:
        turning = last_on_thread if thread is not None else len(xs) - 1
    level = median(ridge_values[-32:]) if ridge_values else float("nan")
    return np.column_stack([xs, ys]), turning, reason, level


def python_ring_walk(time, x, y, step, max_steps):
    """Back propagation's loop as `back_propagation` ran it in Python."""
    h, w = time.shape
    ring = ring_offsets(step)
    frozen = np.zeros((h, w), dtype=bool)
    frozen[y, x] = True
    xs, ys = [x], [y]
    reached = time[y, x] <= 0
    for _ in range(max_steps):
        if reached:
            break
        x0, x1, y0, y1 = max(x - step, 0), min(x + step + 1, w), max(y - step, 0), min(y + step + 1, h)
        square = time[y0:y1, x0:x1]
        k = int(np.argmin(np.where(np.isnan(square), np.inf, square)))
        if square.flat[k] <= 0:
            sy, sx = divmod(k, x1 - x0)
            xs.append(sx + x0)
            ys.append(sy + y0)
            reached = True
            break
        _, bx, by = quickest_on_ring(time, frozen, x, y, ring)
        frozen[y0:y1, x0:x1] = True
        if bx < 0:
            break
        x, y = bx, by
        xs.append(x)
        ys.append(y)
    return np.column_stack([xs, ys]), bool(reached)


def python_descent(time, x, y):
    """Steepest descent's loop as `descent_path` ran it in Python (start first)."""
    h, w = time.shape
    xs, ys = [x], [y]
    current = float(time[y, x])
    for _ in range(h * w):
        if current <= 0:
            break
        best_slope, bx, by, bt = 0.0, -1, -1, current
        for (dx, dy), length in zip(_OFFSETS, _STEP_LENGTH):
            nx, ny = x + dx, y + dy
            if 0 <= nx < w and 0 <= ny < h:
                t = time[ny, nx]
                slope = (current - t) / length
                if slope > best_slope:
                    best_slope, bx, by, bt = slope, nx, ny, float(t)
        if bx < 0:
            break
        x, y, current = bx, by, bt
        xs.append(x)
        ys.append(y)
    return np.column_stack([xs, ys])


def strided(a: np.ndarray, fill) -> np.ndarray:
    """``a`` as a non-contiguous window of a larger array (as a tracer's cut maps are)."""
    h, w = a.shape
    big = np.full((h + 7, 2 * w + 3), fill, dtype=a.dtype)
    big[3 : 3 + h, 1 : 1 + 2 * w : 2] = a
    return big[3 : 3 + h, 1 : 1 + 2 * w : 2]


def scene(seed: int):
    """An arrival map with ties (times rounded), unreached (inf) and NaN pixels, a float32
    response with plateaus (ties of the score) and a thread mask; the source pixel."""
    rng = np.random.default_rng(seed)
    h, w = int(rng.integers(12, 40)), int(rng.integers(12, 40))
    source = (int(rng.integers(0, w)), int(rng.integers(0, h)))
    time = np.round(grid_arrival(rng.uniform(0.5, 3.0, (h, w)), source), int(rng.integers(0, 2)))
    holes = rng.random((h, w)) < 0.08
    time[holes] = rng.choice([np.inf, np.nan], int(holes.sum()))
    time[source[1], source[0]] = 0.0
    response = np.round(rng.random((h, w)), 1).astype(np.float32)
    thread = rng.random((h, w)) < 0.8
    return time, response, thread, source


def maps(seed: int):
    time = scene(seed)[0]
    noise = np.round(np.random.default_rng(seed).uniform(-0.5, 20.0, time.shape), 0)  # walls, dead ends
    return [time, noise, strided(time, 5.0)]


@pytest.mark.parametrize("seed", range(16))
def test_front_walk_takes_the_python_steps(seed):
    time, response, thread, source = scene(seed)
    rng = np.random.default_rng(300 + seed)
    h, w = time.shape
    reasons = set()
    for trial in range(8):
        step = int(rng.integers(1, 4))
        x, y = (source if trial % 2 else (int(rng.integers(0, w)), int(rng.integers(0, h))))
        if not np.isfinite(time[y, x]):
            continue
        ring = ring_offsets(step)
        first = None
        if trial % 3 == 0:
            options = [(x + dx, y + dy) for dx, dy in ring if 0 <= x + dx < w and 0 <= y + dy < h and np.isfinite(time[y + dy, x + dx])]
            first = options[int(rng.integers(0, len(options)))] if options else None
        args = dict(
            chi=int(rng.choice([2, 10, 1000])), step=step, thread=thread if trial % 4 else None,
            max_off_thread=int(rng.integers(0, 4)), response=response if trial % 5 else None,
            tie=float(rng.choice([0.0, 1.5])), on_level=float(rng.choice([0.0, 0.4])), first=first,
            straightness=float(rng.choice([0.0, 1.0])), max_steps=int(rng.choice([5, 4 * (h + w) + 1000])),
        )
        for t_map, r_map, m_map in ((time, response, thread), (strided(time, 7.0), strided(response, 9), strided(thread, False))):
            a = dict(args, thread=None if args["thread"] is None else m_map, response=None if args["response"] is None else r_map)
            path, turning, reason, level = python_front_walk(t_map, x, y, **a)
            first_xy = (-1, -1) if first is None else first
            dx, dy, ux, uy = _ring_arrays(step)
            n_path, n_turning, n_reason, n_level = _fmm.front_walk(
                t_map, x, y, a["chi"], step, _ring_array(step), ux, uy, a["thread"], a["max_off_thread"], a["response"],
                a["tie"], a["on_level"], first_xy[0], first_xy[1], a["straightness"], a["max_steps"],
            )
            np.testing.assert_array_equal(n_path, path)
            assert n_turning == turning
            assert ("max-steps", "turning", "left-thread", "dead-end")[n_reason] == reason
            assert (np.isnan(n_level) and np.isnan(level)) or n_level == level
            # and through the public function
            front = front_propagation(t_map, (x, y), a["chi"], step=step, thread=a["thread"], max_off_thread=a["max_off_thread"],
                                      response=a["response"], tie=a["tie"], on_level=a["on_level"], first=first,
                                      straightness=a["straightness"], max_steps=a["max_steps"])
            np.testing.assert_array_equal(front.path, path)
            assert front.turning_index == turning and front.reason == reason
            reasons.add(reason)
    assert reasons  # some walks ran


@pytest.mark.parametrize("seed", range(12))
def test_ring_walk_takes_the_python_steps(seed):
    rng = np.random.default_rng(100 + seed)
    for time in maps(seed):
        h, w = time.shape
        for _ in range(6):
            x, y, step = int(rng.integers(0, w)), int(rng.integers(0, h)), int(rng.integers(1, 5))
            max_steps = int(rng.choice([3, 4 * (h + w) + 1000]))
            expected, reached = python_ring_walk(time, x, y, step, max_steps)
            path, native_reached = _fmm.ring_walk(time, x, y, step, _ring_array(step), max_steps)
            assert native_reached == reached
            np.testing.assert_array_equal(path, expected)


@pytest.mark.parametrize("seed", range(12))
def test_descent_walk_takes_the_python_steps(seed):
    rng = np.random.default_rng(200 + seed)
    for time in maps(seed):
        h, w = time.shape
        for _ in range(6):
            x, y = int(rng.integers(0, w)), int(rng.integers(0, h))
            np.testing.assert_array_equal(_fmm.descent_walk(time, x, y), python_descent(time, x, y))


def test_public_walks_use_the_native_loops():
    time, _, _, source = scene(5)
    h, w = time.shape
    end = max(((x, y) for y in range(h) for x in range(w) if np.isfinite(time[y, x])), key=lambda p: time[p[1], p[0]])
    np.testing.assert_array_equal(descent_path(time, end), python_descent(time, *end)[::-1])
    path, reached = python_ring_walk(time, *end, 2, 4 * (h + w) + 1000)
    if reached:
        walked = back_propagation(time, end, step=2)
        assert tuple(walked[0]) == tuple(path[-1]) and tuple(walked[-1]) == end


def test_walks_reject_a_start_outside_the_map():
    time = np.zeros((5, 6))
    with pytest.raises(ValueError, match="outside"):
        _fmm.ring_walk(time, 6, 0, 1, _ring_array(1), 10)
    with pytest.raises(ValueError, match="outside"):
        _fmm.descent_walk(time, 0, -1)
    dx, dy, ux, uy = _ring_arrays(1)
    with pytest.raises(ValueError, match="outside"):
        _fmm.front_walk(time, 0, 5, 10, 1, _ring_array(1), ux, uy, None, 8, None, 0.0, 0.0, -1, -1, 0.0, 10)
