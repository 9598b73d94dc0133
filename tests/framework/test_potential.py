"""The potential P̃ = P + w (eq. 9-10): both forms, positivity, dynamic range, defaults."""

from __future__ import annotations

import numpy as np
import pytest
from suturekit.framework import potential as potential_module
from suturekit.framework.plugin import FilterParams
from suturekit.framework.potential import gradient_magnitude, potential_image

FORMS = ("ridge", "boundary")


def ridge_profile(shape=(21, 41), centre=20.0, width=3.0) -> np.ndarray:
    """A response map shaped like a thread's: a vertical Gaussian ridge peaking at 1."""
    x = np.arange(shape[1], dtype=np.float64)
    return np.tile(np.exp(-0.5 * ((x - centre) / width) ** 2), (shape[0], 1))


@pytest.mark.parametrize("form", FORMS)
@pytest.mark.parametrize("shape", [(21, 41), (1, 1), (1, 9), (9, 1)])
def test_finite_positive_float64(form, shape):
    response = np.random.default_rng(0).random(shape).astype(np.float32)
    result = potential_image(response, form=form)
    assert result.dtype == np.float64 and result.shape == shape
    assert np.isfinite(result).all() and (result > 0).all()


@pytest.mark.parametrize("form", FORMS)
def test_bad_values_in_the_response_stay_finite(form):
    response = np.array([[np.nan, np.inf, -np.inf], [-1.0, 2.0, 0.5]])
    result = potential_image(response, form=form)
    assert np.isfinite(result).all() and (result > 0).all()


@pytest.mark.parametrize("form", FORMS)
def test_zero_response_costs_xi_to_the_minus_four_plus_w(form):
    result = potential_image(np.zeros((5, 6)), form=form, s=3.0, xi=0.2, w=0.01)
    np.testing.assert_allclose(result, 0.2**-4 + 0.01)


def test_ridge_is_cheapest_on_the_centreline():
    response = ridge_profile()
    result = potential_image(response, form="ridge")
    row = result[10]
    assert int(np.argmin(row)) == 20
    # Monotone: cost falls as the response rises towards the centre.
    assert np.all(np.diff(row[:21]) < 0) and np.all(np.diff(row[20:]) > 0)


def test_boundary_is_cheapest_on_the_edges():
    # Eq. 10 as printed: fast where T changes most, i.e. about one width either side of the peak.
    response = ridge_profile(centre=20.0, width=3.0)
    row = potential_image(response, form="boundary", s=10.0)[10]
    left_fastest, right_fastest = int(np.argmin(row[:20])), 21 + int(np.argmin(row[21:]))
    assert abs(left_fastest - 17) <= 1 and abs(right_fastest - 23) <= 1
    assert row[20] > 10 * row.min()  # the centreline (zero gradient) is slow


def test_boundary_on_a_ramp_uses_its_slope():
    slope = 0.02
    response = np.tile(np.arange(30) * slope, (4, 1))
    result = potential_image(response, form="boundary", s=2.0, xi=0.1, w=0.0)
    np.testing.assert_allclose(result, (2.0 * slope + 0.1) ** -4)
    np.testing.assert_allclose(gradient_magnitude(response), slope)


def test_gain_speeds_up_the_thread():
    response = ridge_profile()
    slow, fast = (potential_image(response, s=s)[10, 20] for s in (1.0, 5.0))
    assert fast < slow


def test_w_is_the_floor():
    result = potential_image(np.ones((3, 3)), s=1e6, xi=0.1, w=0.5)
    assert result.min() >= 0.5 and result.min() < 0.5 + 1e-12


def test_default_dynamic_range_is_moderate():
    # Defaults: a strong thread is 10^4..10^6 times faster than the background, a faint one
    # (T = 0.05) already 100 times.
    result = potential_image(np.array([[0.0, 0.05, 1.0]]))[0]
    assert 1e4 <= result[0] / result[2] <= 1e6
    assert result[0] / result[1] >= 100


def test_defaults_match_filter_params():
    p = FilterParams()
    assert (p.s, p.xi, p.w) == (
        potential_module.DEFAULT_S,
        potential_module.DEFAULT_XI,
        potential_module.DEFAULT_W,
    )


@pytest.mark.parametrize("kwargs", [{"form": "edges"}, {"s": 0.0}, {"xi": -1.0}, {"w": -0.1}])
def test_rejects_bad_arguments(kwargs):
    with pytest.raises(ValueError):
        potential_image(np.zeros((4, 4)), **kwargs)


def test_rejects_a_non_2d_response():
    with pytest.raises(ValueError):
        potential_image(np.zeros((4, 4, 3)))


@pytest.mark.parametrize("form", ["ridge", "boundary"])
def test_a_box_gives_the_potential_of_a_response_zero_outside_it(form):
    rng = np.random.default_rng(2)
    response = rng.random((40, 70)).astype(np.float32)
    response[3, 5] = np.nan
    box = (11, 6, 52, 31)
    outside_zeroed = np.zeros_like(response)
    outside_zeroed[6:31, 11:52] = response[6:31, 11:52]
    expected = potential_image(outside_zeroed, form=form, s=7.0, xi=0.2, w=0.01)
    result = potential_image(response, form=form, s=7.0, xi=0.2, w=0.01, box=box)
    assert result.dtype == np.float64
    assert np.array_equal(result, expected)
    assert not np.array_equal(result, potential_image(response, form=form, s=7.0, xi=0.2, w=0.01))
    with pytest.raises(ValueError, match="box"):
        potential_image(response, box=(0, 0, 71, 10))


def test_the_input_is_never_changed():
    response = np.linspace(-0.5, 1.5, 60).reshape(6, 10)
    before = response.copy()
    potential_image(response)
    potential_image(response, box=(1, 1, 8, 5))
    assert np.array_equal(response, before)
