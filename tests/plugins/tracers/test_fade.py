"""A thread that fades towards its far end: the far end is relayed along it (`relay_thread_end`),
but not onto a fainter line that carries on from the end."""
from __future__ import annotations

import numpy as np
import pytest
from helpers.tracing import (
    TRACE_FUNCTIONS,
    dense_polyline,
    grid_arrival,
    ridge_cost,
    ridge_response,
)
from suturekit.plugins.tracers._thread import thread_component
from suturekit.plugins.tracers.geodesic import GeodesicParams, thread_end

SHAPE = (50, 220)
THREAD = dense_polyline(np.array([[10.0, 25.0], [200.0, 25.0]]))


def _scene(fade_to: float, clutter: float = 0.0):
    """A straight thread whose response falls linearly from 1 at the tip (x = 10) to
    ``fade_to`` at its end (x = 200), and a line of response ``clutter`` carrying on from the
    end to x = 215 (0: none)."""
    xx = np.arange(SHAPE[1], dtype=np.float64)
    gain = np.clip(1.0 - (1.0 - fade_to) * (xx - 10.0) / 190.0, fade_to, 1.0)
    response = ridge_response(SHAPE, THREAD, 1.2) * gain[None, :].astype(np.float32)
    response[:, 201:] = 0.0
    if clutter > 0:
        tail = dense_polyline(np.array([[201.0, 25.0], [215.0, 25.0]]))
        response = np.maximum(response, clutter * ridge_response(SHAPE, tail, 1.2) * (xx > 200)[None, :])
    time = grid_arrival(ridge_cost(response), (10, 25))
    return time, response.astype(np.float32), response > 0.1


def _far_end(fade_relays: int, scene):
    time, response, mask = scene
    thread = thread_component(mask, (10, 25), snap_px=6, bridge_px=2)
    return thread_end(time, response, mask, thread, GeodesicParams(on_level=0.4, fade_relays=fade_relays))


def test_the_far_end_is_relayed_along_a_thread_that_fades():
    scene = _scene(fade_to=0.25)
    short = _far_end(0, scene)
    relayed = _far_end(4, scene)
    # at the tip's level the last stretch (response below 0.4) does not count as thread
    assert short[0] < 175
    assert relayed[0] >= 195
    # a thread that does not fade ends where it ends either way
    steady = _scene(fade_to=1.0)
    assert _far_end(0, steady)[0] >= 195 and _far_end(4, steady) == _far_end(0, steady)


def test_the_relay_does_not_step_down_onto_a_fainter_line():
    # the thread fades to 0.6, then a line of 0.15 carries on from its end: 0.4 x the level near
    # the end (~0.6) is 0.24, so the line is not thread
    end = _far_end(4, _scene(fade_to=0.6, clutter=0.15))
    assert end[0] <= 202


@pytest.mark.parametrize("name", sorted(TRACE_FUNCTIONS))
def test_tracers_reach_the_end_of_a_fading_thread(name):
    time, response, mask = _scene(fade_to=0.25)
    trace = TRACE_FUNCTIONS[name](time, response, mask, np.array([10.0, 25.0]))
    assert trace.end[0] > 190
    if name == "geodesic":  # its end is the far end itself (front-back's walk follows the fade here)
        short = TRACE_FUNCTIONS[name](time, response, mask, np.array([10.0, 25.0]), fade_relays=0)
        assert short.end[0] < trace.end[0] - 10
