"""Front and back propagation on hand-made arrival maps (Section IV-C, eq. 22, Fig. 4-5)."""
from __future__ import annotations

from itertools import pairwise

import numpy as np
import pytest
from helpers.tracing import grid_arrival
from suturekit.plugins.tracers import back_propagation, descent_path, front_propagation
from suturekit.plugins.tracers._walk import arrival_slope, join_pixels, ring_offsets

BACKGROUND = 1000.0


def band_map(lateral: float = 1.5) -> np.ndarray:
    """Fig. 4: a 3-px band along y = 10 from x = 5 to 40, M = (x - 5) + lateral·|y - 10| on it.

    With 1 < lateral < 2 the band's side pixels next to the tip, (5, 9) and (5, 11), are slower
    than the first step forward (6, 10) but quicker than the second (7, 10): the trap of Fig. 4.
    """
    yy, xx = np.mgrid[0:21, 0:50].astype(np.float64)
    band = (np.abs(yy - 10) <= 1) & (xx >= 5) & (xx <= 40)
    time = np.where(band, (xx - 5) + lateral * np.abs(yy - 10), BACKGROUND + np.abs(xx - 5) + np.abs(yy - 10))
    return time


def naive_walk(time: np.ndarray, start: tuple[int, int], steps: int) -> list[tuple[int, int]]:
    """The walk without the frozen set: the quickest neighbour not yet on the path."""
    h, w = time.shape
    path = [start]
    for _ in range(steps):
        x, y = path[-1]
        options = [
            (time[y + dy, x + dx], (x + dx, y + dy))
            for dx in (-1, 0, 1)
            for dy in (-1, 0, 1)
            if (dx or dy) and 0 <= x + dx < w and 0 <= y + dy < h and (x + dx, y + dy) not in path
        ]
        path.append(min(options)[1])
    return path


def test_zigzag_trap_is_real_without_the_frozen_set():
    path = naive_walk(band_map(), (5, 10), 6)
    xs = [x for x, _ in path]
    assert any(b < a for a, b in pairwise(xs)), f"the naive walk should step back: {path}"


def test_frozen_set_walks_straight_along_the_band():
    time = band_map()
    band = time < BACKGROUND
    front = front_propagation(time, (5, 10), chi=5, step=1, thread=band, max_off_thread=3)
    on_band = front.path[: front.turning_index + 1]
    assert np.all(np.diff(on_band[:, 0]) == 1), on_band.tolist()
    assert np.all(on_band[:, 1] == 10)
    assert front.reason == "left-thread"
    assert tuple(front.path[front.turning_index]) == (40, 10)


def test_the_walk_stops_when_it_leaves_the_thread():
    time = band_map()
    band = time < BACKGROUND
    for limit in (2, 5):
        front = front_propagation(time, (5, 10), chi=1000, step=1, thread=band, max_off_thread=limit)
        off = ~band[front.path[:, 1], front.path[:, 0]]
        assert front.reason == "left-thread"
        assert off[-(limit + 1) :].all() and not off[-(limit + 2)]


def loop_map(length: int = 40, chi_room: int = 30) -> tuple[np.ndarray, np.ndarray]:
    """Fig. 5 with the paper's boundary potential: the thread's outline is a quick closed loop
    (two lanes y = 8 and y = 12 joined by rounded caps at x = 5 and x = 5 + length); M is the
    distance along the loop from the tip (5, 10), the shorter way round."""
    h, w = 21, 5 + length + chi_room
    loop = np.zeros((h, w), bool)
    x_end = 5 + length
    loop[8, 6:x_end] = loop[12, 6:x_end] = True
    loop[9:12, 5] = loop[9:12, x_end] = True
    cost = np.where(loop, 1.0, 500.0)
    return grid_arrival(cost, (5, 10)), loop


@pytest.mark.parametrize("chi", [3, 6, 11])
def test_turning_point_fig5(chi):
    time, loop = loop_map()
    front = front_propagation(time, (5, 10), chi=chi, step=1)
    assert front.reason == "turning"
    path_times = time[front.path[:, 1], front.path[:, 0]]
    larger = [int((path_times[:i] > path_times[i]).sum()) for i in range(len(path_times))]
    # the stop is the first point with chi larger members before it, and the walk ends there
    assert larger[-1] >= chi and max(larger[:-1]) < chi
    assert front.turning_index == len(front.path) - 1
    # it went round the far cap (x = 45) and is on the way back, about chi/2 px past the cap
    turn = front.path[-1]
    assert loop[turn[1], turn[0]]
    assert (front.path[:, 0] == 45).any()
    peak = int(np.argmax(path_times))
    assert 0 < len(path_times) - 1 - peak <= chi
    assert np.hypot(*(turn - np.array([45, 10]))) <= chi + 3


def test_larger_chi_turns_later():
    time, _ = loop_map()
    lengths = [len(front_propagation(time, (5, 10), chi=c, step=1).path) for c in (2, 4, 8, 16)]
    assert lengths == sorted(lengths) and lengths[0] < lengths[-1]


def test_back_propagation_reaches_the_tip_along_the_loop():
    time, loop = loop_map()
    path = back_propagation(time, (45, 10), step=1)
    assert tuple(path[0]) == (5, 10) and tuple(path[-1]) == (45, 10)
    assert loop[path[:, 1], path[:, 0]].all()
    steps = np.abs(np.diff(path, axis=0)).max(axis=1)
    assert (steps == 1).all()


def test_back_propagation_with_a_wider_step_stays_connected():
    time = band_map()
    path = back_propagation(time, (38, 10), step=3)
    assert tuple(path[0]) == (5, 10) and tuple(path[-1]) == (38, 10)
    assert (np.abs(np.diff(path, axis=0)).max(axis=1) == 1).all()
    assert (time[path[:, 1], path[:, 0]] < BACKGROUND).all()


def test_descent_path_falls_strictly_to_the_source():
    rng = np.random.default_rng(3)
    cost = rng.uniform(0.5, 5.0, (40, 50))
    time = grid_arrival(cost, (7, 31))
    path = descent_path(time, (45, 2))
    assert tuple(path[0]) == (7, 31) and tuple(path[-1]) == (45, 2)
    assert np.all(np.diff(time[path[:, 1], path[:, 0]]) > 0)


def test_walks_never_step_on_unreached_pixels():
    time = band_map()
    time[time >= BACKGROUND] = np.inf
    front = front_propagation(time, (5, 10), chi=1000, step=1)
    assert front.reason == "dead-end"
    assert np.isfinite(time[front.path[:, 1], front.path[:, 0]]).all()


def test_ring_offsets_and_join():
    assert len(ring_offsets(1)) == 8 and len(ring_offsets(3)) == 24
    assert all(max(abs(dx), abs(dy)) == 3 for dx, dy in ring_offsets(3))
    joined = join_pixels(np.array([[0, 0], [3, 1], [3, -2]]))
    assert tuple(joined[0]) == (0, 0) and tuple(joined[-1]) == (3, -2)
    assert (np.abs(np.diff(joined, axis=0)).max(axis=1) == 1).all()


def test_arrival_slope_reads_the_potential():
    cost = np.full((30, 30), 2.0)
    cost[:, 15:] = 7.0
    time = grid_arrival(cost, (2, 15))
    ys, xs = np.array([15, 15]), np.array([8, 25])
    assert np.allclose(arrival_slope(time, xs, ys), [2.0, 7.0], rtol=1e-9)


def test_bad_inputs():
    with pytest.raises(ValueError, match="outside"):
        front_propagation(band_map(), (60, 10))
    with pytest.raises(ValueError, match="chi"):
        front_propagation(band_map(), (5, 10), chi=0)


def test_the_compiled_arrival_slope_is_numpys_bit_for_bit():
    rng = np.random.default_rng(3)
    time = np.cumsum(rng.uniform(0.0, 3.0, (40, 50)), axis=1) + rng.uniform(0.0, 1.0, (40, 1))
    time[rng.random(time.shape) < 0.15] = np.inf  # never reached
    time[:2] = np.inf
    ys, xs = np.mgrid[0:40, 0:50]
    xs, ys = xs.ravel(), ys.ravel()  # every pixel: the edges, unreached pixels and their neighbours
    native = arrival_slope(time, xs, ys)
    reference = arrival_slope(time, xs, ys, native=False)
    assert np.array_equal(native, reference)
    assert np.isinf(native).sum() > 100 and (np.isfinite(native) & (native > 0)).sum() > 1000
    with pytest.raises(ValueError, match="outside"):
        arrival_slope(time, np.array([50]), np.array([0]))
