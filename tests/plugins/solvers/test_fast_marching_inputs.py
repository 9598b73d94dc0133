"""`arrival_time`: input checking and conversion, early stopping."""

from __future__ import annotations

import numpy as np
import pytest
from suturekit.plugins.solvers import arrival_time


def _speed(shape=(30, 40), seed=0):
    return np.random.default_rng(seed).uniform(0.5, 2.0, shape)


# -------------------------------------------------------------------------------- bad input
@pytest.mark.parametrize(
    ("value", "reason"),
    [(np.nan, "NaN"), (np.inf, "inf"), (-np.inf, "inf"), (0.0, "<= 0"), (-1.0, "<= 0")],
)
def test_bad_speed_values(value, reason):
    speed = _speed()
    speed[7, 11] = value
    with pytest.raises(
        ValueError, match=rf"speed must be finite and > 0: 1 pixel\(s\) {reason}.*x=11, y=7"
    ):
        arrival_time(speed, (3, 3))


@pytest.mark.parametrize("value", [1e-120, 1e120])
def test_speed_beyond_the_representable_range(value):
    speed = _speed()
    speed[2, 2] = value
    with pytest.raises(ValueError, match="speed must lie within"):
        arrival_time(speed, (3, 3))


def test_extreme_but_valid_speeds_give_finite_scaled_times():
    speed = _speed()
    source = (3, 3)
    reference = arrival_time(speed, source)
    for scale in (1e-90, 1e90):
        np.testing.assert_allclose(
            arrival_time(speed * scale, source) * scale, reference, rtol=1e-12
        )


def test_many_sources():
    speed = _speed((60, 70))
    every_other = np.argwhere(np.ones((60, 70), bool))[::2, ::-1]  # 2100 sources as (x, y)
    time = arrival_time(speed, np.concatenate([every_other, every_other]))
    assert (time[every_other[:, 1], every_other[:, 0]] == 0).all() and np.isfinite(time).all()


@pytest.mark.parametrize(
    ("speed", "match"),
    [
        (np.ones(10), "2-D"),
        (np.ones((4, 5, 3)), "2-D"),
        (np.ones((0, 5)), "empty"),
        (np.array([["a", "b"], ["c", "d"]]), "real numeric"),
        (np.ones((3, 3), dtype=complex), "real numeric"),
        (np.ones((3, 3), dtype=bool), "real numeric"),
        (np.array([[1, None], [1, 1]], dtype=object), "real numeric"),
    ],
)
def test_bad_speed_arrays(speed, match):
    with pytest.raises(ValueError, match=match):
        arrival_time(speed, (0, 0))


@pytest.mark.parametrize(
    ("sources", "match"),
    [
        (np.zeros((0, 2)), "empty"),
        ([], "shape"),
        ([1, 2, 3], "shape"),
        (np.zeros((2, 3)), "shape"),
        ([[40, 5]], "outside the 40x30 image"),
        ([[-0.6, 5]], "outside"),
        ([[3, 29.5]], "outside"),
        ([[3, 3], [3, -1]], "source 1 .* outside"),
        ([np.nan, 3], "finite"),
        (["a", "b"], "real numbers"),
    ],
)
def test_bad_sources(sources, match):
    with pytest.raises(ValueError, match=match):
        arrival_time(_speed(), sources)


@pytest.mark.parametrize(
    ("options", "match"),
    [
        ({"scheme": "fast"}, "scheme"),
        ({"order": 3}, "order"),
        ({"order": True}, "order"),
        ({"combine": "max"}, "combine"),
        ({"max_time": -1.0}, "max_time"),
        ({"max_time": float("nan")}, "max_time"),
        ({"stop_mask": np.ones((3, 3), bool)}, "shape"),
        ({"stop_mask": np.ones((30, 40))}, "bool"),
        ({"source_radius": -1}, "source_radius"),
        ({"source_radius": 1.5}, "source_radius"),
    ],
)
def test_bad_options(options, match):
    with pytest.raises(ValueError, match=match):
        arrival_time(_speed(), (3, 3), **options)


# ------------------------------------------------------------------------------- conversion
@pytest.mark.parametrize("scheme", ["fmm", "mfmm"])
def test_any_layout_and_dtype_gives_the_same_map(scheme):
    speed = _speed((25, 33))
    source = (10, 12)
    expected = arrival_time(speed, source, scheme=scheme)
    fortran = np.asfortranarray(speed)
    strided = np.zeros((50, 66))
    strided[::2, ::2] = speed
    assert not strided[::2, ::2].flags.c_contiguous
    for variant in (fortran, strided[::2, ::2], speed.T.copy().T, speed[::-1, ::-1][::-1, ::-1]):
        np.testing.assert_array_equal(arrival_time(variant, source, scheme=scheme), expected)
    single = speed.astype(np.float32)
    np.testing.assert_array_equal(
        arrival_time(single, source, scheme=scheme),
        arrival_time(single.astype(np.float64), source, scheme=scheme),
    )
    integers = np.random.default_rng(1).integers(1, 5, (25, 33))
    for dtype in (np.int64, np.uint8, np.int16):
        np.testing.assert_array_equal(
            arrival_time(integers.astype(dtype), source, scheme=scheme),
            arrival_time(integers.astype(np.float64), source, scheme=scheme),
        )


def test_sources_are_rounded_to_the_nearest_pixel():
    speed = _speed()
    expected = arrival_time(speed, (5, 7))
    for near in ((5.4, 6.6), (4.5, 7.49), [[5.0, 7.0]], np.array([5, 7], dtype=np.int32)):
        np.testing.assert_array_equal(arrival_time(speed, near), expected)
    time = arrival_time(speed, [[5.4, 6.6], [20.2, 25.7]])
    assert time[7, 5] == 0.0 and time[26, 20] == 0.0


def test_duplicate_sources_are_one_source():
    speed = _speed()
    np.testing.assert_array_equal(
        arrival_time(speed, [[5, 7], [5, 7], [5.2, 6.9]]), arrival_time(speed, (5, 7))
    )


def test_output_is_a_fresh_float64_array():
    speed = _speed()
    time = arrival_time(speed, (1, 1))
    assert time.dtype == np.float64 and time.shape == speed.shape and time.flags.c_contiguous
    assert not np.shares_memory(time, speed)


def test_one_pixel_image():
    assert arrival_time(np.ones((1, 1)), (0, 0)).tolist() == [[0.0]]
    row = arrival_time(np.full((1, 5), 2.0), (0, 0), scheme="fmm")
    np.testing.assert_allclose(row, [[0.0, 0.5, 1.0, 1.5, 2.0]])


# ---------------------------------------------------------------------------- early stopping
@pytest.mark.parametrize("scheme", ["fmm", "mfmm"])
def test_stop_mask_freezes_the_mask_and_leaves_later_pixels_inf(scheme):
    speed = _speed((60, 80))
    source = (10, 30)
    full = arrival_time(speed, source, scheme=scheme)
    mask = np.zeros(speed.shape, bool)
    mask[25:35, 12:30] = True
    stopped = arrival_time(speed, source, scheme=scheme, stop_mask=mask)
    reached = np.isfinite(stopped)
    assert reached[mask].all()
    np.testing.assert_array_equal(stopped[reached], full[reached])  # what is reached is final
    last = full[mask].max()
    assert (full[~reached] >= last).all()  # stopped right after the mask's latest pixel
    assert reached.sum() < 0.5 * reached.size
    assert np.isinf(stopped[:, 60:]).all()


def test_stop_mask_accepts_integers_and_an_empty_mask_stops_at_once():
    speed = _speed()
    mask = np.zeros(speed.shape, np.uint8)
    mask[3, 3:9] = 1
    np.testing.assert_array_equal(
        arrival_time(speed, (3, 3), stop_mask=mask),
        arrival_time(speed, (3, 3), stop_mask=mask.astype(bool)),
    )
    seeded = arrival_time(speed, (10, 10), stop_mask=np.zeros(speed.shape, bool), source_radius=1)
    assert np.isfinite(seeded).sum() == 9  # the source and its seeded block


@pytest.mark.parametrize("scheme", ["fmm", "mfmm"])
def test_max_time(scheme):
    speed = _speed((50, 50))
    full = arrival_time(speed, (25, 25), scheme=scheme)
    limit = float(np.median(full))
    limited = arrival_time(speed, (25, 25), scheme=scheme, max_time=limit)
    within = full <= limit
    np.testing.assert_array_equal(limited[within], full[within])
    assert np.isinf(limited[~within]).all()
    zero = arrival_time(speed, (25, 25), scheme=scheme, max_time=0)
    assert np.isfinite(zero).sum() == 1 and zero[25, 25] == 0.0


def test_max_time_applies_to_the_seeded_block():
    speed = np.ones((20, 20))
    time = arrival_time(speed, (10, 10), source_radius=2, max_time=1.5)
    assert np.isfinite(time).sum() == 9  # distances 0, 1 and sqrt 2 of the 5x5 block
