"""The extension's walk loops (`_fmm.ring_walk`, `_fmm.descent_walk`) take exactly the steps of
the Python rules they replace (restated here as plain loops), ties, NaN, inf and strided maps
included."""
from __future__ import annotations

import numpy as np
import pytest
from helpers.tracing import grid_arrival
from suturekit.plugins.solvers import _fmm
from suturekit.plugins.tracers._walk import _OFFSETS, _STEP_LENGTH, _quickest_on_ring, _ring_array, ring_offsets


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
        _, bx, by = _quickest_on_ring(time, frozen, x, y, ring)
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


def maps(seed: int):
    """Arrival maps with ties (times rounded), unreached (inf) and NaN pixels, and plain noise
    (walls and dead ends), each also as a strided window of a larger map."""
    rng = np.random.default_rng(seed)
    h, w = int(rng.integers(12, 40)), int(rng.integers(12, 40))
    source = (int(rng.integers(0, w)), int(rng.integers(0, h)))
    time = np.round(grid_arrival(rng.uniform(0.5, 3.0, (h, w)), source), int(rng.integers(0, 2)))
    holes = rng.random((h, w)) < 0.08
    time[holes] = rng.choice([np.inf, np.nan], int(holes.sum()))
    time[source[1], source[0]] = 0.0
    noise = np.round(rng.uniform(-0.5, 20.0, (h, w)), 0)
    big = np.full((h + 7, 2 * w + 3), 5.0)
    big[3 : 3 + h, 1 : 1 + 2 * w : 2] = time
    return [time, noise, big[3 : 3 + h, 1 : 1 + 2 * w : 2]]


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


def test_walks_reject_a_start_outside_the_map():
    time = np.zeros((5, 6))
    with pytest.raises(ValueError, match="outside"):
        _fmm.ring_walk(time, 6, 0, 1, _ring_array(1), 10)
    with pytest.raises(ValueError, match="outside"):
        _fmm.descent_walk(time, 0, -1)
