"""Junctions: a traced path that turns sharply where another line joins the thread (a crease the
thread ends on) is cut there; a thread crossing a line straight, or bending where nothing joins
it, is left alone (hand-made masks and a hand-made arrival map)."""
from __future__ import annotations

import numpy as np
import pytest
from helpers.tracing import dense_polyline, grid_arrival, ridge_cost, ridge_response, u_curve
from suturekit.plugins.tracers import resample_polyline, trace_front_back, trace_geodesic
from suturekit.plugins.tracers._corner import branches_around, junction_corner

SHAPE = (70, 140)


def line(*vertices) -> np.ndarray:
    return resample_polyline(dense_polyline(np.array(vertices, dtype=np.float64)), 1.0)


def through(center, angle_deg: float, half: float) -> np.ndarray:
    """A straight line through ``center`` at ``angle_deg``, ``half`` px each side."""
    c = np.asarray(center, dtype=np.float64)
    d = np.array([np.cos(np.radians(angle_deg)), np.sin(np.radians(angle_deg))])
    return line(c - half * d, c + half * d)


def region_of(*curves) -> np.ndarray:
    return np.maximum.reduce([ridge_response(SHAPE, c) for c in curves]) > 0.2


def test_branches_around_counts_the_lines_a_circle_crosses():
    thread = line([10.0, 35.0], [130.0, 35.0])
    crossing = through([70.0, 35.0], 90.0, 30.0)
    region = region_of(thread, crossing)
    assert branches_around(region, np.array([40.0, 35.0]), 10.0) == 2
    assert branches_around(region, np.array([70.0, 35.0]), 10.0) == 4
    assert branches_around(region, np.array([130.0, 35.0]), 10.0) == 1  # the thread's end
    # the traced path's own crossings do not count: only the crossing line's two runs
    own = region_of(thread)
    assert branches_around(region, np.array([70.0, 35.0]), 10.0, exclude=own) == 2
    assert branches_around(region, np.array([40.0, 35.0]), 10.0, exclude=own) == 0


def test_junction_corner_finds_a_turn_onto_a_joining_line_only():
    onto = line([10.0, 35.0], [100.0, 35.0], list(np.array([100.0, 35.0]) + 30 * np.array([0.5, -0.866])))
    crease = through([100.0, 35.0], -60.0, 30.0)
    at_junction = junction_corner(onto, region_of(onto, crease))
    assert at_junction is not None and 80.0 < at_junction <= 90.0  # where the turn gets sharp
    # the same bend with nothing joining it is a bend of the thread
    assert junction_corner(onto, region_of(onto)) is None
    # a straight crossing is no corner
    straight = line([10.0, 35.0], [130.0, 35.0])
    assert junction_corner(straight, region_of(straight, through([70.0, 35.0], -60.0, 30.0))) is None
    assert junction_corner(onto, region_of(onto, crease), max_turn_deg=180.0) is None
    # a tight U: the circle round the bend crosses the other leg, the thread itself
    u = u_curve(20.3, 29.7, 12.0, 60.0)
    assert junction_corner(u, region_of(u)) is None


def crease_scene():
    """A thread (10, 35) → (100, 35) ending on a crease that crosses its end at 75°; the arrival
    map from the tip reaches the crease's two ends last."""
    thread = line([10.0, 35.0], [100.0, 35.0])
    crease = through([100.0, 35.0], -75.0, 34.0)
    response = np.maximum(ridge_response(SHAPE, thread), ridge_response(SHAPE, crease))
    time = grid_arrival(ridge_cost(response), (10, 35))
    return time, response, response > 0.2, thread


@pytest.mark.parametrize("trace", [trace_front_back, trace_geodesic])
def test_a_turn_onto_a_crease_at_the_end_is_cut(trace):
    time, response, mask, thread = crease_scene()
    onto = trace(time, response, mask, thread[0], end_inset=1.0, junction_turn_deg=180.0)
    assert np.hypot(*(onto.end - thread[-1])) > 30.0, onto.end
    cut = trace(time, response, mask, thread[0], end_inset=1.0)
    assert np.hypot(*(cut.end - thread[-1])) < 2.0, cut.end
