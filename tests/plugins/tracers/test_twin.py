"""Twin ridges: a thread whose response has a ridge along each rim (`_twin`), centred between
them by `refine_centerline` and ended on them by `locate_end`."""
from __future__ import annotations

import numpy as np
import pytest
from helpers.tracing import (
    TRACE_FUNCTIONS,
    dense_polyline,
    distance_to_polyline,
    grid_arrival,
    ridge_cost,
    ridge_response,
)
from suturekit.plugins.tracers import locate_end, refine_centerline, twin_spread
from suturekit.plugins.tracers._centerline import climb
from suturekit.plugins.tracers._twin import twin_partner

STEP = 0.5
OFFSETS = np.arange(-16, 17) * STEP  # -8 .. 8 px


def _profile(*ridges):
    """A profile of Gaussian ridges (centre px, height, sigma px)."""
    return sum(h * np.exp(-0.5 * ((OFFSETS - c) / s) ** 2) for c, h, s in ridges)[None, :]


@pytest.mark.parametrize(("ridges", "partner_at"), [
    ([(-2.0, 0.7, 0.7), (2.0, 0.6, 0.7)], 2.0),  # a rim on each side of a specular stripe
    ([(-1.5, 0.6, 0.6), (2.5, 0.65, 0.6)], 2.5),  # climbed to the nearer one, the partner the other
    ([(0.0, 1.0, 1.2)], None),  # one ridge
    ([(-2.0, 0.7, 0.7), (2.0, 0.2, 0.7)], None),  # the second too low
    ([(-4.5, 0.7, 0.7), (5.0, 0.7, 0.7)], None),  # too far apart for one thread
    ([(-1.0, 0.7, 1.0), (1.0, 0.7, 1.0)], None),  # no valley between them: one wide ridge
])
def test_twin_partner_finds_the_other_rim_only(ridges, partner_at):
    profile = _profile(*ridges)
    partner = twin_partner(profile, climb(profile), STEP)
    if partner_at is None:
        assert partner[0] == -1
    else:
        assert abs(OFFSETS[partner[0]] - partner_at) <= STEP


def _twin_response(shape, curve, half_gap=2.2, sigma=0.8, ends=True):
    """A response with a ridge along each rim of ``curve`` (straight along x): valley on it."""
    upper = curve + [0.0, -half_gap]
    lower = curve + [0.0, half_gap]
    return np.maximum(ridge_response(shape, upper, sigma), 0.9 * ridge_response(shape, lower, sigma))


def test_refinement_centres_a_thread_of_twin_ridges():
    curve = dense_polyline(np.array([[5.0, 20.3], [75.0, 20.3]]))
    response = _twin_response((40, 80), curve)
    path = np.column_stack([np.arange(8, 72), np.full(64, 18)])  # traced along the upper rim
    on_rim = refine_centerline(path, response)
    assert np.abs(on_rim[3:-3, 1] - 18.1).max() < 0.3  # the nearest ridge: the rim
    centred = refine_centerline(path, response, twins=True)
    assert np.abs(centred[3:-3, 1] - 20.3).max() < 0.25
    assert twin_spread(centred, response) == pytest.approx(2.2, abs=0.3)
    # a thread of one ridge is refined as before, twins or not
    single = ridge_response((40, 80), curve, 1.2)
    assert np.array_equal(refine_centerline(path, single, twins=True), refine_centerline(path, single))
    assert twin_spread(refine_centerline(path, single), single) == 0.0


def test_locate_end_reads_a_twin_thread_on_its_rims():
    curve = dense_polyline(np.array([[5.0, 20.0], [50.0, 20.0]]))
    response = _twin_response((40, 80), curve)
    centerline = dense_polyline(np.array([[5.0, 20.0], [44.0, 20.0]]), 1.0)  # traced 6 px short
    out = locate_end(centerline, response, level=0.5, inset=0, across_px=2.2)
    # the rims' half-level contour closes sigma * sqrt(2 ln 2) ~ 0.9 px past their ends
    assert abs(out[-1, 0] - 50.9) < 0.5
    # a centreline wandering a little inside the valley: read on it the response swings by
    # several times and the end is lost; read on the rims it is not
    x = np.arange(5.0, 45.0)
    wandering = np.column_stack([x, 20.0 + 0.8 * np.sin(x / 2.0) * (x < 28)])  # straight over its last 16 px
    assert abs(locate_end(wandering, response, level=0.5, inset=0, across_px=2.2)[-1, 0] - 50.9) < 0.8
    assert abs(locate_end(wandering, response, level=0.5, inset=0)[-1, 0] - 50.9) > 3.0


@pytest.mark.parametrize("name", sorted(TRACE_FUNCTIONS))
def test_tracers_centre_a_thread_of_twin_ridges(name):
    t = np.linspace(0.0, 1.0, 400)
    curve = np.column_stack([10 + 90 * t, 30 + 12 * np.sin(2.5 * t)])
    curve = dense_polyline(curve)
    normals = np.gradient(curve, axis=0)[:, ::-1] * [-1, 1]
    normals /= np.hypot(*normals.T)[:, None]
    response = np.maximum(ridge_response((60, 110), curve + 2.0 * normals, 0.8),
                          ridge_response((60, 110), curve - 2.0 * normals, 0.8))
    tip = np.round(curve[0] + 2.0 * normals[0]).astype(int)
    time = grid_arrival(ridge_cost(response), (int(tip[0]), int(tip[1])))
    mask = response > 0.2
    trace = TRACE_FUNCTIONS[name](time, response, mask, curve[0])
    err = distance_to_polyline(trace.centerline[5:-5], curve)
    assert err.mean() < 0.4
    off = TRACE_FUNCTIONS[name](time, response, mask, curve[0], twin_ridges=False)
    assert distance_to_polyline(off.centerline[5:-5], curve).mean() > 1.5
    assert np.hypot(*(trace.end - curve[-1])) < 3.0


def test_rim_response_reads_a_twin_thread_on_its_rims():
    from suturekit.plugins.tracers._centerline import rim_response, sample_bilinear

    curve = dense_polyline(np.array([[5.0, 20.0], [75.0, 20.0]]))
    response = _twin_response((40, 80), curve)
    axis = dense_polyline(np.array([[10.0, 20.0], [70.0, 20.0]]), 1.0)
    on_axis = sample_bilinear(response, axis)
    on_rims = rim_response(axis, response, twin_spread(axis, response))
    assert on_axis.max() < 0.1 and on_rims.min() > 0.8


def _valleys_by_walking(profile, index, reach):
    """Each side's valley found by walking down a sample at a time, as `twin_partner` first
    did: the reference for the vectorised `first_valleys`."""
    rows, size = np.arange(len(profile)), profile.shape[1]
    out = {}
    for side in (-1, 1):
        valley = index.copy()
        for _ in range(reach):
            ahead = np.clip(valley + side, 0, size - 1)
            go = (ahead != valley) & ((ahead - index) * side <= reach) & (profile[rows, ahead] <= profile[rows, valley])
            valley = np.where(go, ahead, valley)
        out[side] = valley
    return out


def test_first_valleys_match_the_walk_down_to_each_valley():
    from suturekit.plugins.tracers._twin import first_valleys

    rng = np.random.default_rng(3)
    # random two-ridge profiles with noise, plateaus (repeated values) and ridges at the edges
    centres = rng.uniform(-9, 9, (2000, 2))
    heights = rng.uniform(0, 1, (2000, 2))
    profile = np.zeros((2000, len(OFFSETS)))
    for k in range(2):
        profile += heights[:, k, None] * np.exp(-0.5 * ((OFFSETS[None, :] - centres[:, k, None]) / 0.8) ** 2)
    profile += rng.uniform(0, 0.05, profile.shape)
    profile[::7] = np.round(profile[::7], 1)  # plateaus
    for index in (climb(profile), rng.integers(0, len(OFFSETS), 2000)):
        for reach in (3, 16, 40):
            fast, walked = first_valleys(profile, index, reach), _valleys_by_walking(profile, index, reach)
            assert np.array_equal(fast[-1], walked[-1]) and np.array_equal(fast[1], walked[1])
    assert (twin_partner(profile, climb(profile), STEP) >= 0).sum() > 100  # twins are found, not only -1
