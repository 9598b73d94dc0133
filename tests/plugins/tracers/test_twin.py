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


def _curved_twin(stop_short_px=35.0, lower=0.8, lower_short_px=0.0):
    """A curved thread of twin ridges (rims 2 px to either side, the lower one ``lower`` as high,
    ending ``lower_short_px`` before the other) and its centreline traced ``stop_short_px`` short of
    its end (1 px spacing)."""
    from suturekit.plugins.tracers._centerline import _arc_length, resample_polyline

    t = np.linspace(0.0, 1.0, 500)
    curve = dense_polyline(np.column_stack([10 + 130 * t, 40 + 15 * np.sin(2.5 * t)]))
    normals = np.gradient(curve, axis=0)[:, ::-1] * [-1, 1]
    normals /= np.hypot(*normals.T)[:, None]
    s = _arc_length(curve)
    lower_rim = (curve - 2.0 * normals)[s <= s[-1] - lower_short_px]
    response = np.maximum(ridge_response((80, 160), curve + 2.0 * normals, 0.8), lower * ridge_response((80, 160), lower_rim, 0.8))
    short = resample_polyline(curve[s <= s[-1] - stop_short_px], 1.0)
    return curve, response, short


def test_walk_on_rims_carries_a_short_centreline_on_to_the_end_of_its_rims():
    from suturekit.plugins.tracers._centerline import _arc_length, resample_polyline, walk_on_rims

    curve, response, short = _curved_twin()
    spread = twin_spread(short, response)
    assert spread == pytest.approx(2.0, abs=0.3)
    walked = walk_on_rims(short, response, spread, level=0.5, max_px=60)
    assert np.hypot(*(walked[-1] - curve[-1])) < 2.5  # the rims' ends, not 35 px short
    assert distance_to_polyline(walked[len(short) - 10:-3], curve).max() < 0.6  # on the axis between them
    # at most max_px (after backing off the last 6 px)
    limited = walk_on_rims(short, response, spread, level=0.5, max_px=10)
    assert _arc_length(limited)[-1] - _arc_length(short)[-1] == pytest.approx(10.0, abs=1.5)
    # no rims: unchanged; a centreline traced to the rims' end goes on no farther than their blur
    assert np.array_equal(walk_on_rims(short, response, 0.0), short)
    at_end = walk_on_rims(resample_polyline(curve, 1.0), response, spread, level=0.5)
    assert np.hypot(*(at_end[-1] - curve[-1])) < 1.5
    # both rims must go on: where one ends 20 px before the other, so does the walk
    _, one_shorter, _ = _curved_twin(lower_short_px=20.0)
    s = _arc_length(curve)
    stops = walk_on_rims(short, one_shorter, spread, level=0.5, max_px=60)[-1]
    assert np.hypot(*(stops - curve[np.searchsorted(s, s[-1] - 20.0)])) < 2.5



def test_rim_walks_carries_both_views_on_only_where_both_are_twin_and_end_on_one_row():
    from suturekit.plugins.tracers import FrontBackParams
    from suturekit.plugins.tracers._plugin import PreparedView, rim_walks

    curve, response, short = _curved_twin()
    _, shorter_rims, _ = _curved_twin(lower_short_px=20.0)
    _, _, short_right = _curved_twin(stop_short_px=28.0)
    params = FrontBackParams(twin_rim_walk_px=60)

    def views(right_response):
        # the right view: the same thread 40 px to the left (its window's corner 40 px left too)
        return {"left": PreparedView(None, response, None, None, None, np.array([100.0, 10.0]), params),
                "right": PreparedView(None, right_response, None, None, None, np.array([60.0, 10.0]), params)}

    lines = {"left": short + [100.0, 10.0], "right": short_right + [60.0, 10.0]}
    walked = rim_walks(views(response), lines, params)
    for view, corner in (("left", [100.0, 10.0]), ("right", [60.0, 10.0])):
        assert np.hypot(*(walked[view][-1] - corner - curve[-1])) < 2.5
    # the right view's rims end 20 px sooner: the left walk, past the right's end row, is cut back to it
    s = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(curve, axis=0).T))])
    rims_end = curve[np.searchsorted(s, s[-1] - 20.0)]
    cut = rim_walks(views(shorter_rims), lines, params)
    assert abs(cut["left"][-1, 1] - cut["right"][-1, 1]) < 0.5
    assert np.hypot(*(cut["right"][-1] - [60.0, 10.0] - rims_end)) < 2.5
    assert np.hypot(*(cut["left"][-1] - [100.0, 10.0] - rims_end)) < 4.0  # the thread runs at 10° to the rows there
    # with a looser bar on the rows both walks are kept as they are
    loose = rim_walks(views(shorter_rims), lines, FrontBackParams(twin_rim_walk_px=60, appearance_row_px=20))
    assert np.hypot(*(loose["left"][-1] - [100.0, 10.0] - curve[-1])) < 2.5
    # both traced to the rims' end and 1 px on: the walk (it backs off 6 px) redraws the last px and
    # stops where the rims' blur fades, as far as the trace went: no move
    from suturekit.plugins.tracers._centerline import polyline_length, resample_polyline, walk_on_rims

    heading = (curve[-1] - curve[-4]) / np.hypot(*(curve[-1] - curve[-4]))
    full = resample_polyline(np.vstack([curve, curve[-1] + heading]), 1.0)
    redrawn = walk_on_rims(full, response, twin_spread(full, response), level=0.5, max_px=60)
    assert not np.array_equal(redrawn, full) and abs(polyline_length(redrawn) - polyline_length(full)) < 0.5
    assert rim_walks(views(response), {"left": full + [100.0, 10.0], "right": full + [60.0, 10.0]}, params) == {}
    # a view of one ridge, or the rule off: kept
    assert rim_walks(views(ridge_response((80, 160), curve, 1.2)), lines, params) == {}
    assert rim_walks(views(response), lines, FrontBackParams()) == {}


def test_cut_at_row_cuts_a_line_where_it_first_crosses_a_row_past_an_arc():
    from suturekit.plugins.tracers._plugin import cut_at_row

    line = np.column_stack([np.arange(0.0, 21.0), np.r_[np.zeros(10), np.arange(1.0, 12.0)]])  # flat, then down 1 row a px
    cut = cut_at_row(line, 4.5)
    assert cut[-1].tolist() == [13.5, 4.5] and len(cut) == 15
    assert cut_at_row(line, 4.5, after_arc=16.0) is None  # already past the row there
    assert cut_at_row(line, 30.0) is None  # never reached
    assert cut_at_row(line, -1.0) is None  # on the far side all along
