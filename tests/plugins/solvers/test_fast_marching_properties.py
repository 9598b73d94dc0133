"""Properties of `arrival_time` that hold for any input (hypothesis)."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from suturekit.plugins.solvers import COMBINES, arrival_time

SETTINGS = settings(max_examples=40, deadline=None, derandomize=True)  # the same examples on every run
modes = st.sampled_from(
    [("fmm", 1, "min"), ("fmm", 2, "min")] + [("mfmm", o, c) for o in (1, 2) for c in COMBINES]
)


@st.composite
def speed_fields(draw, min_side=3, max_side=48):
    height = draw(st.integers(min_side, max_side))
    width = draw(st.integers(min_side, max_side))
    seed = draw(st.integers(0, 2**32 - 1))
    low = draw(st.floats(0.05, 5.0))
    # a spread of speeds, so no two pixels freeze at exactly the same time (see the transpose test)
    high = low * draw(st.floats(1.5, 20.0))
    return np.random.default_rng(seed).uniform(low, high, (height, width))


@st.composite
def sources_in(draw, shape, max_count=1):
    count = draw(st.integers(1, max_count))
    xs = draw(st.lists(st.integers(0, shape[1] - 1), min_size=count, max_size=count))
    ys = draw(st.lists(st.integers(0, shape[0] - 1), min_size=count, max_size=count))
    return np.column_stack([xs, ys])


@SETTINGS
@given(data=st.data(), mode=modes)
def test_non_decreasing_along_rays(data, mode):
    """Constant speed (to 1e-9): the time grows along every straight ray from the source."""
    height, width = data.draw(st.integers(5, 64)), data.draw(st.integers(5, 64))
    speed = data.draw(st.floats(0.1, 10.0)) * (
        1 + 1e-9 * np.random.default_rng(0).standard_normal((height, width))
    )
    ((sx, sy),) = data.draw(sources_in((height, width)))
    scheme, order, combine = mode
    time = arrival_time(speed, (sx, sy), scheme=scheme, order=order, combine=combine)
    angle = data.draw(st.floats(0, 2 * np.pi))
    steps = np.arange(0, 2 * max(height, width)) * 0.5
    xs = np.floor(sx + steps * np.cos(angle) + 0.5).astype(int)
    ys = np.floor(sy + steps * np.sin(angle) + 0.5).astype(int)
    inside = (xs >= 0) & (xs < width) & (ys >= 0) & (ys < height)
    stop = np.argmin(inside) if not inside.all() else len(inside)
    path = np.array([(x, y) for x, y in zip(xs[:stop], ys[:stop])])
    keep = np.ones(len(path), bool)
    keep[1:] = (np.diff(path, axis=0) != 0).any(axis=1)  # distinct consecutive pixels
    along = time[path[keep, 1], path[keep, 0]]
    assert along[0] == 0.0
    assert (np.diff(along) >= -1e-9 * along.max()).all(), along


@SETTINGS
@given(data=st.data(), mode=modes)
def test_transpose_invariant(data, mode):
    """Exact on fields without exact ties in time. (On a constant field, pixels of equal time
    freeze in row-major order, so at second order whether a pixel's second neighbour along a
    direction is frozen yet can differ between an image and its transpose.)"""
    speed = data.draw(speed_fields())
    sources = data.draw(sources_in(speed.shape, max_count=3))
    scheme, order, combine = mode
    time = arrival_time(speed, sources, scheme=scheme, order=order, combine=combine)
    transposed = arrival_time(
        speed.T, sources[:, ::-1], scheme=scheme, order=order, combine=combine
    )
    np.testing.assert_allclose(transposed.T, time, rtol=1e-12, atol=1e-12)


@SETTINGS
@given(data=st.data())
def test_several_sources_are_the_minimum_of_single_sources(data):
    """First-order fmm. Where two fronts meet, one update may use neighbours of both, so there the
    joint map is earlier, by (1 - 1/√2) of a pixel's travel time for two sources side by side and
    by less than one pixel's in general; the difference fades within a few pixels of the meeting."""
    speed = data.draw(speed_fields(min_side=5))
    sources = data.draw(sources_in(speed.shape, max_count=4))
    joint = arrival_time(speed, sources, scheme="fmm", order=1)
    singles = np.sort([arrival_time(speed, s, scheme="fmm", order=1) for s in sources], axis=0)
    nearest = singles[0]
    slowest = 1.0 / speed.min()
    assert (joint <= nearest + 1e-9).all()
    assert (joint >= nearest - slowest).all()
    if len(sources) > 1:
        far_from_meeting = singles[1] - nearest > 4 * slowest
        np.testing.assert_allclose(
            joint[far_from_meeting], nearest[far_from_meeting], rtol=0, atol=5e-3 * slowest
        )
    else:
        np.testing.assert_array_equal(joint, nearest)


@SETTINGS
@given(data=st.data(), mode=modes)
def test_zero_at_sources_and_positive_elsewhere(data, mode):
    speed = data.draw(speed_fields())
    sources = data.draw(sources_in(speed.shape, max_count=3))
    scheme, order, combine = mode
    time = arrival_time(speed, sources, scheme=scheme, order=order, combine=combine)
    assert np.isfinite(time).all()
    at_source = np.zeros(speed.shape, bool)
    at_source[sources[:, 1], sources[:, 0]] = True
    assert (time[at_source] == 0).all() and (time[~at_source] > 0).all()


@SETTINGS
@given(data=st.data(), scheme=st.sampled_from(["fmm", "mfmm"]))
def test_first_order_never_beats_the_fastest_straight_line(data, scheme):
    """From one source, first-order upwind schemes overestimate: T >= distance / max speed.
    (Second-order ones may undershoot it slightly; so may a pixel between several sources, whose
    fronts the stencil reads as one.)"""
    speed = data.draw(speed_fields())
    sources = data.draw(sources_in(speed.shape))
    time = arrival_time(speed, sources, scheme=scheme, order=1, source_radius=0)
    height, width = speed.shape
    y, x = np.mgrid[0:height, 0:width]
    distance = np.min([np.hypot(x - sx, y - sy) for sx, sy in sources], axis=0)
    assert (time >= distance / speed.max() * (1 - 1e-12)).all()


@SETTINGS
@given(data=st.data(), mode=modes, quantile=st.floats(0.0, 1.0))
def test_pixels_freeze_in_order_of_time(data, mode, quantile):
    """Stopping at max_time keeps exactly the pixels of the full map that are no later."""
    speed = data.draw(speed_fields())
    sources = data.draw(sources_in(speed.shape, max_count=2))
    scheme, order, combine = mode
    full = arrival_time(speed, sources, scheme=scheme, order=order, combine=combine)
    limit = float(np.quantile(full, quantile))
    limited = arrival_time(
        speed, sources, scheme=scheme, order=order, combine=combine, max_time=limit
    )
    within = full <= limit
    np.testing.assert_array_equal(limited[within], full[within])
    assert np.isinf(limited[~within]).all()
