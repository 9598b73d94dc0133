"""Detours: a way down that swings off the thread's line into a blob beside it and back is cut
to its chord; bends, U-turns and chords across background are left alone (hand-made paths and
a hand-made arrival map)."""
from __future__ import annotations

import numpy as np
import pytest
from helpers.tracing import dense_polyline, grid_arrival, ridge_cost, ridge_response, u_curve
from suturekit.plugins.tracers import resample_polyline, trace_front_back, trace_geodesic
from suturekit.plugins.tracers._detour import cut_detours, find_detours
from suturekit.plugins.tracers._walk import join_pixels

SHAPE = (60, 140)


def line(*vertices) -> np.ndarray:
    return resample_polyline(dense_polyline(np.array(vertices, dtype=np.float64)), 1.0)


def pixel_path(points: np.ndarray) -> np.ndarray:
    return join_pixels(np.round(points).astype(np.int64))


def swing_path() -> np.ndarray:
    """Along y = 20, a swing 12 px aside over x = 50-90, and on."""
    return pixel_path(line([10.0, 20.0], [50.0, 20.0], [57.0, 32.0], [83.0, 32.0], [90.0, 20.0], [130.0, 20.0]))


def test_a_swing_off_the_line_is_cut_to_its_chord():
    path = swing_path()
    everywhere = np.ones(SHAPE, dtype=bool)
    detours = find_detours(path, everywhere)
    assert len(detours) == 1
    start, stop = detours[0]
    assert path[start, 0] <= 51 and path[stop, 0] >= 89
    cut = cut_detours(path, everywhere)
    assert np.abs(cut[:, 1] - 20).max() <= 1
    assert np.array_equal(cut[0], path[0]) and np.array_equal(cut[-1], path[-1])
    assert (np.abs(np.diff(cut, axis=0)) <= 1).all()  # still a connected pixel path


def test_a_chord_across_background_is_kept():
    path = swing_path()
    # the thread's mask is the swing itself: the straight chord would cross background
    on_swing = np.zeros(SHAPE, dtype=bool)
    on_swing[path[:, 1], path[:, 0]] = True
    on_swing[18:23, 40:52] = True
    on_swing[18:23, 88:100] = True
    assert find_detours(path, on_swing) == []
    assert np.array_equal(cut_detours(path, on_swing), path)


@pytest.mark.parametrize(
    "points",
    [
        line([10.0, 50.0], [40.0, 50.0], [70.0, 20.0], [70.0, 5.0]),  # a 90° bend
        u_curve(40.0, 60.0, 5.0, 55.0)[::10],  # a U whose legs lie 20 px apart
        line([10.0, 30.0], [130.0, 30.0]),  # straight
    ],
)
def test_a_bend_or_a_u_turn_is_no_detour(points):
    path = pixel_path(points)
    assert find_detours(path, np.ones(SHAPE, dtype=bool)) == []


def swing_scene():
    """A thread (10, 20) → (130, 20), faint over x = 52-88, where a bright line swings 12 px aside
    and back: the arrival map's way down follows the swing."""
    thread = line([10.0, 20.0], [130.0, 20.0])
    swing = line([50.0, 20.0], [57.0, 32.0], [83.0, 32.0], [90.0, 20.0])
    response = ridge_response(SHAPE, thread)
    response[:, 52:89] *= 0.3
    response = np.maximum(response, ridge_response(SHAPE, swing))
    time = grid_arrival(ridge_cost(response), (10, 20))
    return time, response, response > 0.2, thread


@pytest.mark.parametrize("trace", [trace_front_back, trace_geodesic])
def test_the_tracers_cut_the_swing(trace):  # on by default in front-back only
    time, response, mask, thread = swing_scene()
    alone = {"end_inset": 1.0, "junction_turn_deg": 180.0}  # the junction rule would cut at the swing
    swung = trace(time, response, mask, thread[0], detour_px=0.0, **alone)
    assert np.abs(swung.centerline[:, 1] - 20).max() > 10.0
    cut = trace(time, response, mask, thread[0], detour_px=45.0, **alone)
    assert np.abs(cut.centerline[:, 1] - 20).max() < 4.0
    assert np.hypot(*(cut.end - thread[-1])) < 2.0


def test_chords_on_reads_exactly_the_pixels_join_pixels_draws():
    from suturekit.plugins.tracers._detour import _chords_on
    from suturekit.plugins.tracers._walk import join_pixels

    rng = np.random.default_rng(11)
    on_thread = rng.random((80, 90)) < 0.97  # a few holes, so some chords cross one
    starts = rng.integers(0, [90, 80], size=(300, 2))
    stops = np.clip(starts + rng.integers(-30, 31, size=(300, 2)), 0, [89, 79])
    expected = [bool(on_thread[p[:, 1], p[:, 0]].all()) for p in (join_pixels(np.array([a, b])) for a, b in zip(starts, stops))]
    got = _chords_on(starts, stops, on_thread, batch=64)
    assert list(got) == expected
    assert 0 < sum(expected) < len(expected)


def wandering_path(seed: int) -> tuple[np.ndarray, np.ndarray]:
    """A random walk that keeps swinging aside and back (many detours and near-misses), and a
    random blotchy mask over its surroundings."""
    rng = np.random.default_rng(seed)
    heading = np.cumsum(rng.normal(0.0, 0.35, 400)) * 0.3
    wiggle = 6.0 * np.sin(np.arange(400) / rng.uniform(3.0, 9.0)) * (rng.random(400) < 0.6)
    points = np.column_stack([20 + np.cumsum(np.cos(heading)) * 0.9, 100 + np.cumsum(np.sin(heading)) * 0.9 + wiggle])
    path = pixel_path(points)
    path -= path.min(axis=0) - 10  # inside the mask
    shape = (int(path[:, 1].max()) + 20, int(path[:, 0].max()) + 20)
    mask = rng.random(shape) < 0.93
    return path, mask


@pytest.mark.parametrize("seed", range(8))
def test_the_compiled_search_finds_the_numpy_references_detours(seed):
    path, mask = wandering_path(seed)
    for options in ({}, {"max_chord_px": 30.0, "min_ratio": 1.05, "max_angle_deg": 50.0}, {"heading_px": 3}):
        native = find_detours(path, mask, **options)
        assert native == find_detours(path, mask, **options, native=False)
        assert all(isinstance(i, int) and isinstance(j, int) for i, j in native)
    assert find_detours(path, np.ones(mask.shape, bool), max_angle_deg=60.0)  # the walks have detours to find
