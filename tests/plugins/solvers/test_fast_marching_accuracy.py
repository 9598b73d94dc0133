"""Accuracy of `arrival_time` against scikit-fmm and closed-form solutions."""

from __future__ import annotations

import numpy as np
import pytest
from suturekit.plugins.solvers import COMBINES, DEFAULT_COMBINE, arrival_time

SHAPES = [(512, 512), (1080, 1920)]


def _source(shape: tuple[int, int]) -> tuple[int, int]:
    return (shape[1] // 3, shape[0] // 2 + 7)


def _perturbed_unit(shape: tuple[int, int]) -> np.ndarray:
    return 1.0 + 1e-9 * np.random.default_rng(0).standard_normal(shape)


def _speed_case(
    name: str, shape: tuple[int, int], ref
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(speed, exact time, pixels where the exact time is the bounded problem's answer)."""
    source = _source(shape)
    if name == "unit":
        return np.ones(shape), ref.euclidean_time(shape, source), np.ones(shape, bool)
    if name == "perturbed":
        return _perturbed_unit(shape), ref.euclidean_time(shape, source), np.ones(shape, bool)
    k = 2.0 / shape[1]  # speed from 1 to about 3 across the image
    return (
        ref.gradient_speed(shape, k),
        ref.gradient_time(shape, source, k),
        ref.gradient_geodesic_inside(shape, source, k),
    )


def _errors(time: np.ndarray, exact: np.ndarray, where: np.ndarray) -> tuple[float, float]:
    error = np.abs(time - exact)[where]
    return float(error.mean()), float(error.max())


# ------------------------------------------------------------------------------ fmm = scikit-fmm
@pytest.mark.parametrize("case", ["unit", "perturbed", "gradient"])
@pytest.mark.parametrize("order", [1, 2])
def test_fmm_equals_scikit_fmm(case, order, ref):
    shape = (200, 300)
    speed, _, _ = _speed_case(case, shape, ref)
    source = _source(shape)
    ours = arrival_time(speed, source, scheme="fmm", order=order)
    theirs = ref.skfmm_point_source(speed, source, order)
    # scikit-fmm's source pixel is 1e-9 off zero, its neighbours 1e-9 early
    np.testing.assert_allclose(ours, theirs, rtol=0, atol=1e-6)


def test_fmm_first_order_is_the_paper_update(ref):
    """Eq. 13-14 by hand: the diagonal pixel gets (Mx + My + sqrt(2 P² - (Mx - My)²)) / 2."""
    speed = np.array([[1.0, 2.0, 1.0], [4.0, 1.0, 1.0], [1.0, 1.0, 1.0]])
    time = arrival_time(speed, (0, 0), scheme="fmm", order=1)
    mx, my = 1 / 2.0, 1 / 4.0  # right and lower neighbours of the source
    expected = (mx + my + np.sqrt(2 * 1.0**2 - (mx - my) ** 2)) / 2
    assert time[0, 0] == 0.0
    assert time[0, 1] == pytest.approx(mx) and time[1, 0] == pytest.approx(my)
    assert time[1, 1] == pytest.approx(expected, rel=1e-12)


# ---------------------------------------------------------------------------- mfmm vs exact
@pytest.mark.parametrize("shape", SHAPES, ids=lambda s: f"{s[0]}x{s[1]}")
@pytest.mark.parametrize("case", ["perturbed", "gradient"])
def test_mfmm_beats_scikit_fmm_second_order(shape, case, ref):
    speed, exact, where = _speed_case(case, shape, ref)
    source = _source(shape)
    assert where.mean() > 0.95  # the closed form holds almost everywhere
    ours = arrival_time(speed, source)  # mfmm, order 2, default combine
    theirs = ref.skfmm_point_source(speed, source, 2)
    our_l1, our_linf = _errors(ours, exact, where)
    their_l1, their_linf = _errors(theirs, exact, where)
    assert our_l1 <= 0.7 * their_l1, (our_l1, their_l1)
    assert our_linf <= 1.1 * their_linf, (our_linf, their_linf)


@pytest.mark.parametrize("case", ["unit", "perturbed", "gradient"])
@pytest.mark.parametrize("combine", COMBINES)
@pytest.mark.parametrize("order", [1, 2])
def test_mfmm_sane_in_every_mode(case, combine, order, ref):
    shape = (160, 240)
    speed, exact, where = _speed_case(case, shape, ref)
    source = _source(shape)
    time = arrival_time(speed, source, scheme="mfmm", order=order, combine=combine)
    assert time.dtype == np.float64 and time.shape == shape
    assert not np.isnan(time).any() and np.isfinite(time).all()
    assert time[source[1], source[0]] == 0.0
    assert (time >= 0).all()
    # every mode is more accurate than first-order scikit-fmm
    first_l1, _ = _errors(ref.skfmm_point_source(speed, source, 1), exact, where)
    assert _errors(time, exact, where)[0] < first_l1


@pytest.mark.parametrize("case", ["perturbed", "gradient"])
def test_default_combine_is_the_most_accurate(case, ref):
    shape = (300, 400)
    speed, exact, where = _speed_case(case, shape, ref)
    source = _source(shape)
    errors = {c: _errors(arrival_time(speed, source, combine=c), exact, where) for c in COMBINES}
    best = errors[DEFAULT_COMBINE]
    for combine, (l1, linf) in errors.items():
        assert best[0] <= l1 and best[1] <= linf, (combine, errors)


def test_source_seeding_is_exact_for_constant_speed(ref):
    shape = (40, 50)
    speed = np.full(shape, 2.5)
    source = (20, 17)
    time = arrival_time(speed, source, source_radius=3)
    block = np.s_[source[1] - 3 : source[1] + 4, source[0] - 3 : source[0] + 4]
    np.testing.assert_allclose(
        time[block], ref.euclidean_time(shape, source)[block] / 2.5, rtol=1e-12
    )
