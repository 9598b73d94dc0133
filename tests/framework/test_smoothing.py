"""`SmoothingSplines`: the same splines as scipy's make_smoothing_spline, built once per x."""
from __future__ import annotations

import numpy as np
import pytest
from scipy.interpolate import make_smoothing_spline
from suturekit.framework.smoothing import SmoothingSplines, divided_difference_weights


def sample(n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    x = np.cumsum(rng.uniform(0.2, 3.0, n))
    y = np.column_stack([np.sin(x / 7), np.cos(x / 5), x / 9]) * 40 + rng.normal(0, 0.7, (n, 3))
    return x, y


@pytest.mark.parametrize("n", [5, 6, 9, 40, 251])
@pytest.mark.parametrize("lam", [0.0, 1e-3, 2.5, 4e3, 1e8])
def test_equals_scipy_bit_for_bit(n, lam):
    x, y = sample(n, seed=n)
    splines = SmoothingSplines(x)
    for values in (y, y[:, 1]):  # (N, D) and (N,)
        ours, theirs = splines.fit(values, lam), make_smoothing_spline(x, values, lam=lam)
        assert np.array_equal(ours.t, theirs.t) and ours.k == theirs.k == 3
        assert np.array_equal(ours.c, theirs.c)
        dense = np.linspace(x[0], x[-1], 3 * n)
        assert np.array_equal(ours(dense), theirs(dense))


def test_one_basis_serves_many_fits():
    x, y = sample(30, seed=1)
    splines = SmoothingSplines(x)
    smooth, rough = splines.fit(y, 1e4), splines.fit(y, 1e-4)
    # more penalty, smaller residual wiggle: the heavier fit is further from the data
    assert np.abs(smooth(x) - y).mean() > 5 * np.abs(rough(x) - y).mean()


def test_divided_difference_weights_annihilate_low_degrees():
    x = np.array([[0.0, 1.0, 3.0, 4.5, 7.0], [1.0, 2.0, 2.5, 6.0, 8.0]])
    w = divided_difference_weights(x)
    for degree in range(4):  # the 4th divided difference of a cubic or less is 0
        assert np.allclose((w * x**degree).sum(axis=1), 0.0, atol=1e-12)
    assert np.allclose((w * x**4).sum(axis=1), 1.0)


def test_rejects_bad_abscissas_and_penalties():
    with pytest.raises(ValueError, match="at least 5"):
        SmoothingSplines(np.arange(4.0))
    with pytest.raises(ValueError, match="increasing"):
        SmoothingSplines(np.array([0.0, 1.0, 1.0, 2.0, 3.0]))
    splines = SmoothingSplines(np.arange(6.0))
    with pytest.raises(ValueError, match="lam"):
        splines.fit(np.zeros(6), -1.0)
    with pytest.raises(ValueError, match="rows"):
        splines.fit(np.zeros(7), 1.0)
