"""The rules that decide where a traced thread ends: corners, the thread's extent along the
path (response mass, width, gradual fade), branch ends of the arrival map, weighing candidate
ends, the end hook, and the last fall of the response (small hand-made arrays)."""
from __future__ import annotations

import numpy as np
import pytest
from helpers.tracing import dense_polyline, grid_arrival, ridge_cost, ridge_response
from suturekit.plugins.tracers import (
    locate_end,
    resample_polyline,
    trace_front_back,
    trace_geodesic,
)
from suturekit.plugins.tracers._corner import first_corner, turn_angles
from suturekit.plugins.tracers._ends import arrival_peaks, longest_thread, thread_length
from suturekit.plugins.tracers._extent import thread_extent, thread_profile
from suturekit.plugins.tracers._walk import descent_path

SHAPE = (60, 140)


def line(*vertices) -> np.ndarray:
    return resample_polyline(dense_polyline(np.array(vertices, dtype=np.float64)), 1.0)


def test_turn_angles_of_a_corner_and_of_a_straight_line():
    straight = line([0.0, 0.0], [40.0, 0.0])
    assert np.nanmax(turn_angles(straight, 8)) < 1e-6
    corner = line([0.0, 0.0], [30.0, 0.0], [30.0, 30.0])
    angles = turn_angles(corner, 8)
    assert np.isnan(angles[:8]).all() and np.isnan(angles[-8:]).all()
    assert abs(np.nanmax(angles) - 90.0) < 1.0 and abs(int(np.nanargmax(angles)) - 30) <= 1


def test_first_corner_finds_a_corner_not_a_gentle_bend():
    corner = line([0.0, 0.0], [50.0, 0.0], [80.0, 25.0])  # turns by 40°, then
    hook = line([0.0, 0.0], [50.0, 0.0], [35.0, 20.0])  # turns back by 127°
    assert first_corner(corner, max_turn_deg=45.0) is None
    assert abs(first_corner(hook, max_turn_deg=45.0) - 50.0) < 2.0
    assert first_corner(hook, max_turn_deg=45.0, after_px=55.0) is None  # only corners past 55 px
    assert first_corner(hook, max_turn_deg=180.0) is None
    angles = np.linspace(0.0, np.pi / 2, 200)
    arc = resample_polyline(np.column_stack([60 * np.cos(angles), 60 * np.sin(angles)]), 1.0)
    assert first_corner(arc, max_turn_deg=45.0) is None  # R = 60 px turns 7.6° per 8 px


def test_thread_extent_cuts_where_the_response_steps_down_for_good():
    thread = line([10.0, 30.0], [80.0, 30.0])
    faint = line([80.0, 30.0], [130.0, 30.0])
    response = np.maximum(ridge_response(SHAPE, thread), 0.2 * ridge_response(SHAPE, faint))
    path = line([10.0, 30.0], [130.0, 30.0])
    last = thread_extent(path, response, level=0.4)
    assert abs(path[last, 0] - 80.0) < 3.0
    assert thread_extent(path, response, level=0.0) == len(path) - 1


def test_thread_extent_keeps_a_dip_that_recovers():
    path = line([10.0, 30.0], [130.0, 30.0])
    response = ridge_response(SHAPE, path)
    response[:, 50:70] *= 0.2  # a faint stretch mid-thread
    assert thread_extent(path, response, level=0.4) >= len(path) - 2


def test_thread_extent_cuts_a_blob_past_the_end_when_width_counts():
    thread = line([10.0, 30.0], [90.0, 30.0])
    blob = line([90.0, 30.0], [125.0, 30.0])
    response = np.maximum(ridge_response(SHAPE, thread, 1.2), ridge_response(SHAPE, blob, 4.0))
    path = line([10.0, 30.0], [125.0, 30.0])
    assert thread_extent(path, response, level=0.4) >= len(path) - 2  # as strong: mass alone keeps it
    last = thread_extent(path, response, level=0.4, max_widening=2.0)
    assert abs(path[last, 0] - 90.0) < 5.0  # the wide blob's flank starts before it


def test_thread_extent_follows_a_gradual_fade_but_not_a_step():
    path = line([10.0, 30.0], [130.0, 30.0])
    fading = ridge_response(SHAPE, path) * np.clip(1.0 - (np.arange(SHAPE[1]) - 70.0) / 80.0, 0.25, 1.0)
    cut = thread_extent(path, fading.astype(np.float32), level=0.6)
    assert path[cut, 0] < 110.0  # below 0.6 of the median from x ≈ 108 on
    assert thread_extent(path, fading.astype(np.float32), level=0.6, fade=0.6) >= len(path) - 2
    stepped = ridge_response(SHAPE, path)
    stepped[:, 100:] *= 0.2
    last = thread_extent(path, stepped, level=0.4, fade=0.6)
    assert abs(path[last, 0] - 100.0) < 3.0


def branch_scene():
    """A thread (10, 30) → (130, 30) with a shorter branch leaving it at x = 40, the arrival map
    from the thread's start."""
    thread = line([10.0, 30.0], [130.0, 30.0])
    branch = line([40.0, 30.0], [70.0, 55.0])
    response = np.maximum(ridge_response(SHAPE, thread), ridge_response(SHAPE, branch))
    time = grid_arrival(ridge_cost(response), (10, 30))
    return time, response, response > 0.2, thread, branch


def test_arrival_peaks_are_the_branch_ends_latest_first():
    time, _response, mask, thread, branch = branch_scene()
    peaks = arrival_peaks(time, mask, radius=10, count=4)
    assert len(peaks) >= 2
    assert np.hypot(*(np.array(peaks[0]) - thread[-1])) < 3.0
    assert any(np.hypot(*(np.array(p) - branch[-1])) < 3.0 for p in peaks[1:])
    assert arrival_peaks(time, np.zeros_like(mask), radius=10, count=4) == []


def test_longest_thread_prefers_the_end_whose_way_down_carries_the_thread_farthest():
    time, response, mask, thread, branch = branch_scene()
    branch_end = tuple(int(v) for v in np.round(branch[-1]))
    thread_end = tuple(int(v) for v in np.round(thread[-1]))

    def way_down(end):
        return descent_path(time, end)

    options = {"reference": way_down(branch_end), "level": 0.4, "max_off_thread": 0.2, "bridge_px": 2}
    end, path = longest_thread([(branch_end, 0.0), (thread_end, 10.0)], way_down, response, mask, **options)
    assert end == thread_end and np.array_equal(path[-1], thread_end)
    # a handicap larger than the lead keeps the first end
    end, _ = longest_thread([(branch_end, 0.0), (thread_end, 200.0)], way_down, response, mask, **options)
    assert end == branch_end
    typical = float(np.median(thread_profile(thread, response)[0]))
    along = thread_length(way_down(thread_end), response, typical=typical, halfwidth=1.2, level=0.4)
    aside = thread_length(way_down(branch_end), response, typical=typical, halfwidth=1.2, level=0.4)
    assert abs(along - 120.0) < 4.0 and abs(aside - 69.0) < 4.0


def hook_scene():
    """A thread (10, 30) → (100, 30) whose end touches a short line going back at 135°."""
    thread = line([10.0, 30.0], [100.0, 30.0])
    hook = line([100.0, 30.0], [86.0, 44.0])
    response = np.maximum(ridge_response(SHAPE, thread), ridge_response(SHAPE, hook))
    time = grid_arrival(ridge_cost(response), (10, 30))
    return time, response, response > 0.2, thread, hook


@pytest.mark.parametrize("trace", [trace_front_back, trace_geodesic])
def test_a_hook_at_the_end_is_cut_off(trace):
    time, response, mask, thread, _hook = hook_scene()
    cut = trace(time, response, mask, thread[0], end_inset=1.0)
    assert np.hypot(*(cut.end - thread[-1])) < 4.0, cut.end  # the corner is rounded by the smoothing
    assert cut.centerline[:, 1].max() < 33.0


def test_without_the_hook_rule_the_geodesic_tracer_runs_onto_the_hook():
    time, response, mask, thread, hook = hook_scene()
    kept = trace_geodesic(
        time, response, mask, thread[0], end_inset=1.0, hook_px=0.0, candidates=0, junction_turn_deg=180.0
    )  # the junction rule would cut the hook as well
    assert np.hypot(*(kept.end - hook[-1])) < 4.0, kept.end


def test_locate_end_takes_the_last_fall_before_a_brighter_end():
    curve = dense_polyline(np.array([[5.0, 15.0], [60.0, 15.0]]))
    response = ridge_response((30, 80), curve, 1.2)
    response[:, 44:54] *= 0.35  # a faint stretch, then the end brightens again
    centerline = resample_polyline(np.array([[5.0, 15.0], [60.0, 15.0]]), 1.0)
    last = locate_end(centerline, response, inset=0, last_fall=True)
    first = locate_end(centerline, response, inset=0, last_fall=False)
    assert last[-1, 0] > 59.0
    assert first[-1, 0] < 46.0


def test_the_geodesic_tracer_weighs_branch_ends_against_the_farthest_pixel():
    # a branch leaving the thread at 70° is reached last, but its way down turns off the thread
    shape = (80, 140)
    thread = line([10.0, 30.0], [130.0, 30.0])
    branch = line([40.0, 30.0], [50.0, 57.0], [128.0, 57.0])
    response = np.maximum(ridge_response(shape, thread), ridge_response(shape, branch))
    time = grid_arrival(ridge_cost(response), (10, 30))
    mask = response > 0.2
    farthest = trace_geodesic(time, response, mask, thread[0], end_inset=1.0, candidates=0, junction_turn_deg=180.0)
    assert np.hypot(*(farthest.end - branch[-1])) < 3.0, farthest.end
    weighed = trace_geodesic(time, response, mask, thread[0], end_inset=1.0)
    assert np.hypot(*(weighed.end - thread[-1])) < 2.0, weighed.end


def test_start_at_puts_the_tip_first_and_drops_what_lies_behind_or_too_close():
    from suturekit.plugins.tracers._common import start_at

    drifted = line([8.0, 31.5], [60.0, 30.0])  # the refined path began 2 px behind, 1.5 px aside
    tip = np.array([10.0, 30.0])
    anchored = start_at(drifted, tip)
    np.testing.assert_array_equal(anchored[0], tip)
    ahead = (anchored[1:] - tip) @ np.array([1.0, 0.0])
    assert ahead.min() > 2.9  # nothing behind the tip nor within clear_px (3 px) of it
    assert np.array_equal(anchored[-1], drifted[-1])


@pytest.mark.parametrize("trace", [trace_front_back, trace_geodesic])
def test_the_centreline_starts_at_the_given_sub_pixel_tip(trace):
    thread = line([10.0, 30.0], [100.0, 30.0])
    response = ridge_response(SHAPE, thread)
    time = grid_arrival(ridge_cost(response), (10, 30))
    tip = np.array([10.4, 30.3])  # the arrival map starts from its pixel
    anchored = trace(time, response, response > 0.2, tip, anchor_tip=True)
    np.testing.assert_allclose(anchored.centerline[0], tip)
    loose = trace(time, response, response > 0.2, tip)  # the default: the paper's
    assert np.hypot(*(loose.centerline[0] - tip)) > 0.1
