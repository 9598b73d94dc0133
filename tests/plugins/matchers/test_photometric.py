"""Photometric disparity refinement: the disparity measured from the images along the thread."""
from __future__ import annotations

import numpy as np
import pytest
from helpers.photometric_pair import HEIGHT, WIDTH, background, left_points, render, true_disparity
from suturekit.framework.plugin import StageContext
from suturekit.plugins.matchers.interpolated import Interpolated
from suturekit.plugins.matchers.photometric import refine_disparity


@pytest.fixture(scope="module")
def pair() -> tuple[np.ndarray, np.ndarray]:
    return render("left"), render("right")


def test_a_wandering_disparity_is_brought_back_to_the_images(pair):
    points = left_points()
    truth = true_disparity(points[:, 1])
    wandering = truth + 0.6 * np.sin(points[:, 1] / 15.0)  # the traced centrelines' error
    refined, measured = refine_disparity(*pair, points, wandering)
    assert measured.sum() > 0.9 * len(points) / 2  # one in two (spacing_px 2), nearly all where measured
    assert np.abs(wandering - truth).mean() > 0.35
    # what is left is the bias of the surface behind the thread, which lies 10 px deeper
    assert np.abs(refined - truth).mean() < 0.1
    assert np.abs(refined - truth).max() < 0.3


def test_a_right_disparity_stays(pair):
    points = left_points()
    truth = true_disparity(points[:, 1])
    refined, _ = refine_disparity(*pair, points, truth)
    assert np.abs(refined - truth).mean() < 0.1
    assert np.abs(refined - truth).max() < 0.3



def test_a_disparity_far_off_is_found_by_the_wide_search_only(pair):
    points = left_points()
    truth = true_disparity(points[:, 1])
    # one view's trace swung 7 px off the thread for 30 rows: the row crossings' disparity with it
    off = (points[:, 1] >= 100) & (points[:, 1] < 130)
    given = truth + np.where(off, -7.0, 0.0)
    narrow, _ = refine_disparity(*pair, points, given)
    assert np.abs(narrow - truth)[off].mean() > 3.0  # out of the narrow search's reach (3 px)
    wide, measured = refine_disparity(*pair, points, given, wide_search_px=9.0)
    assert measured[off].sum() >= 0.4 * off.sum()
    # (the correction is interpolated between measured points, every 2 px: the given disparity's
    # 7 px steps at either edge of the stretch leave a point on each side half corrected)
    inner = (points[:, 1] >= 101) & (points[:, 1] < 128)
    outer = (points[:, 1] < 99) | (points[:, 1] > 130)
    assert np.abs(wide - truth)[inner].max() < 0.3
    assert np.abs(wide - truth)[outer].max() < 0.3
    # where the given disparity was right the wide search changes nothing (but the float32
    # rounding of sample positions in its wider crop of the images)
    assert np.allclose(wide[~off & (points[:, 1] < 90)], narrow[~off & (points[:, 1] < 90)], atol=1e-4)
    # a wide minimum only a little deeper does not count
    strict, _ = refine_disparity(*pair, points, given, wide_search_px=9.0, wide_ratio=1e-6)
    assert np.allclose(strict, narrow, atol=1e-4)

def test_a_stretch_along_the_rows_is_not_measured_but_interpolated():
    # a thread that runs down, then along a row, then down again
    image = np.full((120, 200), 0.7, np.float32)
    points = np.vstack([
        np.column_stack([np.full(30, 50.0), np.arange(20.0, 50.0)]),
        np.column_stack([np.arange(50.0, 110.0), np.full(60, 50.0)]),
        np.column_stack([np.full(30, 110.0), np.arange(50.0, 80.0)]),
    ])
    disparity = np.full(len(points), 20.0)
    _, measured = refine_disparity(image, image, points, disparity)
    flat = (points[:, 1] == 50.0) & (points[:, 0] > 60) & (points[:, 0] < 100)
    assert not measured[flat].any()


def test_fewer_than_two_measurements_leave_the_disparity_as_given():
    image = np.zeros((50, 50), np.uint8)  # nothing to compare: no strict minimum anywhere
    points = np.column_stack([np.full(10, 25.0), np.arange(20.0, 30.0)])
    disparity = np.linspace(5, 6, 10)
    refined, measured = refine_disparity(image, image, points, disparity)
    assert not measured.any()
    np.testing.assert_array_equal(refined, disparity)


def test_mismatched_lengths_are_rejected():
    with pytest.raises(ValueError, match="disparities"):
        refine_disparity(np.zeros((9, 9)), np.zeros((9, 9)), np.zeros((4, 2)), np.zeros(3))


def test_the_interpolated_matcher_uses_the_images_with_photometric(pair):
    points = left_points()
    truth = true_disparity(points[:, 1])
    wobble = 0.6 * np.sin(points[:, 1] / 15.0)
    right_trace = np.column_stack([points[:, 0] - truth - wobble, points[:, 1]])
    inputs = {"centerline": {"left": points, "right": right_trace},
              "image": {"left": pair[0], "right": pair[1]}}
    ctx = StageContext(stage="match", view=None, rng=np.random.default_rng(0))
    errors = {}
    for photometric in (False, True):
        out = Interpolated(Interpolated.Params(photometric=photometric)).run(inputs, ctx)
        disparity = out["left"][:, 0] - out["right"][:, 0]
        errors[photometric] = np.abs(disparity - true_disparity(out["left"][:, 1])).mean()
    assert errors[False] > 0.3
    assert errors[True] < 0.1


def test_refill_gaps_interpolates_a_long_gap_anew_from_the_measured_disparities():
    from suturekit.plugins.matchers.interpolated import refill_gaps

    x = np.arange(0.0, 200.0)
    points = np.column_stack([x, np.full_like(x, 50.0)])
    truth = 40.0 + 0.0004 * (x - 100.0) ** 2  # a gently curving disparity profile
    measured = ((x < 60) | (x > 140)) & (x % 2 == 0)  # every other point, as refine_disparity measures
    given = truth.copy()
    given[~measured] += 3.0 * np.sin(x[~measured] / 9.0)  # a row interpolation that swings
    refilled = refill_gaps(points, given, measured, window=18.0, max_slope=1.0)
    gap = (x > 58) & (x < 142)
    assert np.abs(given[gap] - truth[gap]).max() > 2.0
    assert np.abs(refilled[gap] - truth[gap]).max() < 0.3
    # short gaps (one point between two measured ones) and the measured points stay as given
    short = ~measured & ~gap  # one point between two measured ones
    np.testing.assert_array_equal(refilled[short], given[short])
    np.testing.assert_array_equal(refilled[measured], given[measured])


@pytest.mark.parametrize("shape", [(254, 13, 117, 3), (1, 1, 5, 3), (7, 1, 117, 2), (3, 13, 1, 4), (9, 13, 117), (9, 4, 6, 1)])
def test_mean_over_patch_is_numpys_mean_bit_for_bit(shape):
    from suturekit.plugins.matchers.photometric import _mean_over_patch

    rng = np.random.default_rng(sum(shape))
    values = ((rng.random(shape) * 2 - 1) * 10.0 ** rng.uniform(-3, 3, shape)).astype(np.float32)
    expected = values.mean(axis=2, keepdims=True)
    got = _mean_over_patch(values)
    assert got.dtype == np.float32 and got.shape == expected.shape
    np.testing.assert_array_equal(got, expected)


# --------------------------------------------------------------------------- along the rows
def bent_thread_x() -> np.ndarray:
    return np.arange(20.0, 300.0, 0.25)


def bent_thread_y(x: np.ndarray, bend: float) -> np.ndarray:
    """A thread that comes down to row 120, runs along the rows from x 70 to 250 (|dy/dx| <=
    0.22 * bend / 4) with gentle bends, and goes down again."""
    steep = 0.02 * (np.maximum(70.0 - x, 0.0) ** 2 + np.maximum(x - 250.0, 0.0) ** 2)
    return 120.0 + bend * np.sin((x - 40.0) / 18.0) + steep


def bump(x: np.ndarray) -> np.ndarray:
    """Its disparity: 30 px, and 5 px more where it arches towards the cameras in the middle."""
    return 30.0 + 5.0 * np.exp(-(((x - 160.0) / 30.0) ** 2))


def render_along_rows(view: str, bend: float, grain: bool = True) -> np.ndarray:
    """The thread (a Gaussian profile, σ 1.3 px) with the grain of a braided suture along it (its
    darkness varies along the thread: smoothed noise, the same in both views) on the textured
    surface it lies on, 1 px farther; without ``grain`` a plain thread on a plain surface."""
    from scipy.ndimage import gaussian_filter1d
    from scipy.spatial import cKDTree

    x = bent_thread_x()
    noise = gaussian_filter1d(np.random.default_rng(5).normal(size=len(x)), 4.0)  # 1 px of x is 4 samples
    darkness = 1.0 + 0.5 * noise / np.abs(noise).max() if grain else np.ones(len(x))
    centre = np.column_stack([x - (bump(x) if view == "right" else 0.0), bent_thread_y(x, bend)])
    yy, xx = np.mgrid[0:HEIGHT, 0:WIDTH].astype(np.float64)
    distance, nearest = cKDTree(centre).query(np.column_stack([xx.ravel(), yy.ravel()]))
    image = background(xx + (29.0 if view == "right" else 0.0), yy) if grain else np.full(xx.shape, 0.6)
    image -= 0.35 * darkness[nearest].reshape(xx.shape) * np.exp(-0.5 * (distance.reshape(xx.shape) / 1.3) ** 2)
    return (np.clip(image, 0, 1) * 255).round().astype(np.uint8)


def along_rows_case(bend: float, grain: bool = True):
    """The left centreline from x 40 to 280, measured only outside 70 < x < 250, the disparity
    between given as the straight line that an interpolation across the stretch draws."""
    from suturekit.plugins.matchers.photometric import refine_along_rows  # noqa: F401

    x = np.arange(40.0, 280.0, 1.0)
    points = np.column_stack([x, bent_thread_y(x, bend)])
    truth = bump(x)
    measured = ((x < 70) | (x > 250)) & (x % 2 == 0)
    given = truth.copy()
    inside = (x >= 70) & (x <= 250)
    given[inside] = np.interp(x[inside], [70.0, 250.0], [bump(np.array([70.0]))[0], bump(np.array([250.0]))[0]])
    return (render_along_rows("left", bend, grain), render_along_rows("right", bend, grain)), points, truth, given, measured


def test_a_bump_along_the_rows_is_measured_with_patches_bent_with_the_thread():
    from suturekit.plugins.matchers.photometric import refine_along_rows

    images, points, truth, given, measured = along_rows_case(bend=4.0)
    _, short_patches = refine_disparity(*images, points, given)
    inside = (points[:, 0] > 100) & (points[:, 0] < 220)
    assert not short_patches[inside].any()  # too flat for the short patches (|dy/ds| < 0.3)
    refined, looked = refine_along_rows(*images, points, given, measured)
    assert looked[inside].all() and not looked[measured].any()
    assert np.abs(given - truth)[inside].max() > 4.5
    assert np.abs(refined - truth)[inside].max() < 2.0
    assert np.abs(refined - truth)[inside].mean() < 0.7
    np.testing.assert_array_equal(refined[measured], given[measured])


def test_a_straight_stretch_along_the_rows_is_left_as_given():
    # a plain straight thread along a row on a plain surface: a shift only slides it along
    # itself, there is nothing to measure
    from suturekit.plugins.matchers.photometric import refine_along_rows

    images, points, truth, given, measured = along_rows_case(bend=0.0, grain=False)
    refined, looked = refine_along_rows(*images, points, given, measured)
    assert looked.sum() > 100
    # only the patches that reach the bends at the stretch's ends find anything (within a few
    # tenths of a pixel of the truth there); the 5 px bump in the middle stays unseen, nothing is invented
    assert np.abs(refined - given).max() < 0.75


def test_along_the_rows_without_a_stretch_changes_nothing():
    from suturekit.plugins.matchers.photometric import refine_along_rows

    images, points, truth, given, _ = along_rows_case(bend=4.0)
    every = np.ones(len(points), dtype=bool)
    refined, looked = refine_along_rows(*images, points, given, every)
    assert not looked.any()
    np.testing.assert_array_equal(refined, given)


def test_the_interpolated_matcher_measures_along_the_rows_with_photometric_rows():
    from scipy.ndimage import gaussian_filter1d

    images, points, truth, _, _ = along_rows_case(bend=4.0)
    # the right trace's rows wander by a few tenths of a pixel (tracing error), which throws
    # grazing row crossings far along the rows
    wander = gaussian_filter1d(np.random.default_rng(1).normal(size=len(points)), 6.0)
    right_trace = np.column_stack([points[:, 0] - truth, points[:, 1] + 0.3 * wander / np.abs(wander).max()])
    inputs = {"centerline": {"left": points, "right": right_trace}, "image": {"left": images[0], "right": images[1]}}
    ctx = StageContext(stage="match", view=None, rng=np.random.default_rng(0))
    errors = {}
    for rows in (False, True):
        out = Interpolated(Interpolated.Params(photometric=True, photometric_rows=rows)).run(inputs, ctx)
        disparity = out["left"][:, 0] - out["right"][:, 0]
        errors[rows] = np.abs(disparity - bump(out["left"][:, 0])).max()
    assert errors[False] > 4.0
    assert errors[True] < 2.0


def test_a_lone_measured_point_inside_a_stretch_is_looked_at_again():
    # one point in the middle "measured" at the interpolation's value (a false minimum that the
    # short patches found near a wrong start): it does not split the stretch and tie it there
    from suturekit.plugins.matchers.photometric import refine_along_rows

    images, points, truth, given, measured = along_rows_case(bend=4.0)
    centre = int(np.argmin(np.abs(points[:, 0] - 160.0)))
    measured = measured.copy()
    measured[centre] = True
    assert abs(given[centre] - truth[centre]) > 4.5
    tied, _ = refine_along_rows(*images, points, given, measured, min_run_px=0.0)
    assert abs(tied[centre] - truth[centre]) > 4.5
    refined, looked = refine_along_rows(*images, points, given, measured)
    assert looked[centre]
    assert abs(refined[centre] - truth[centre]) < 2.0


def test_the_disparity_path_finds_the_thread_where_the_row_crossings_are_far_off(pair):
    from suturekit.plugins.matchers.photometric import adopt_path, disparity_path

    points = left_points()
    truth = true_disparity(points[:, 1])
    # the right trace wandered off the thread for 40 rows: its row crossings 15 px off there,
    # beyond any local search
    off = (points[:, 1] >= 90) & (points[:, 1] < 130)
    given = truth + np.where(off, 15.0, 0.0)
    path = disparity_path(*pair, points, given)
    at = path.index
    assert np.abs(path.disparity - truth[at]).max() < 0.5
    assert np.all(path.cost <= path.cost_at(given[at]) + 1e-9)
    adopted, taken = adopt_path(points, given, path)
    assert taken[off].sum() >= 0.4 * off.sum() and not taken[~off & (np.abs(points[:, 1] - 110) > 25)].any()
    inner = (points[:, 1] >= 92) & (points[:, 1] < 128)  # a step: the samples are 2 px apart
    assert np.abs(adopted - truth)[inner].max() < 0.5
    # where the given disparity was right it stays as it was
    far = np.abs(points[:, 1] - 110) > 25
    np.testing.assert_array_equal(adopted[far], given[far])


def test_the_disparity_path_does_not_wander_where_the_strips_see_no_thread():
    from suturekit.plugins.matchers.photometric import adopt_path, disparity_path

    rng = np.random.default_rng(3)
    left = (rng.random((HEIGHT, WIDTH)) * 255).astype(np.uint8)
    right = (rng.random((HEIGHT, WIDTH)) * 255).astype(np.uint8)  # unrelated: nothing matches
    points = left_points()
    given = true_disparity(points[:, 1])
    path = disparity_path(left, right, points, given)
    assert np.median(path.cost) > 0.8  # unrelated strips differ by about their energy and more
    adopted, taken = adopt_path(points, given, path)
    assert taken.mean() < 0.2


def test_the_cheapest_path_trades_the_costs_against_changes():
    from suturekit.plugins.matchers.photometric import _cheapest_path

    costs = np.ones((6, 5))
    costs[np.arange(6), [1, 1, 4, 1, 1, 1]] = 0.0  # one sample's minimum far off
    np.testing.assert_array_equal(_cheapest_path(costs, 0.5), [1, 1, 1, 1, 1, 1])  # a jump costs 3
    np.testing.assert_array_equal(_cheapest_path(costs, 0.1), [1, 1, 4, 1, 1, 1])  # 0.6: cheaper


def test_the_disparity_path_rejects_too_few_points():
    from suturekit.plugins.matchers.photometric import disparity_path

    with pytest.raises(ValueError, match="at least 2"):
        disparity_path(np.zeros((9, 9)), np.zeros((9, 9)), np.zeros((1, 2)), np.zeros(1))


def test_the_interpolated_matcher_takes_the_path_with_photometric_path(pair):
    points = left_points()
    truth = true_disparity(points[:, 1])
    wander = np.where((points[:, 1] >= 90) & (points[:, 1] < 130), 15.0 * np.sin(np.pi * (points[:, 1] - 90) / 40.0), 0.0)
    right_trace = np.column_stack([points[:, 0] - truth - wander, points[:, 1]])
    inputs = {"centerline": {"left": points, "right": right_trace},
              "image": {"left": pair[0], "right": pair[1]}}
    ctx = StageContext(stage="match", view=None, rng=np.random.default_rng(0))
    errors = {}
    for on in (False, True):
        out = Interpolated(Interpolated.Params(photometric=True, photometric_path=on)).run(inputs, ctx)
        disparity = out["left"][:, 0] - out["right"][:, 0]
        errors[on] = np.abs(disparity - true_disparity(out["left"][:, 1])).max()
    assert errors[False] > 5.0
    assert errors[True] < 0.5


def test_the_cheapest_path_is_the_viterbi_optimum():
    from suturekit.plugins.matchers.photometric import _cheapest_path

    def optimum(costs, change):  # every transition weighed: O(K^2) per row
        total = costs[0].copy()
        jump = change * np.abs(np.arange(costs.shape[1])[:, None] - np.arange(costs.shape[1])[None, :])
        for row in costs[1:]:
            total = (total[None, :] + jump).min(axis=1) + row
        return total.min()

    rng = np.random.default_rng(0)
    for _ in range(100):
        n, k = rng.integers(2, 30), rng.integers(2, 40)
        costs, change = rng.random((n, k)), 0.5 * rng.random()
        path = _cheapest_path(costs, change)
        assert path.shape == (n,) and path.min() >= 0 and path.max() < k
        spent = costs[np.arange(n), path].sum() + change * np.abs(np.diff(path)).sum()
        assert spent == pytest.approx(optimum(costs, change), abs=1e-9)


def test_repair_disparity_looks_only_round_the_suspect_stretch(pair, monkeypatch):
    from suturekit.plugins.matchers import photometric

    points = left_points()
    truth = true_disparity(points[:, 1])
    off = (points[:, 1] >= 90) & (points[:, 1] < 130)
    given = truth + np.where(off, 15.0, 0.0)
    looked_at = []
    real = photometric.disparity_path

    def spy(left, right, pts, disparity, **kw):
        looked_at.append(len(pts))
        return real(left, right, pts, disparity, **kw)

    monkeypatch.setattr(photometric, "disparity_path", spy)
    repaired, adopted = photometric.repair_disparity(*pair, points, given)
    assert looked_at and max(looked_at) < len(points)  # a stretch round the suspect samples, not the whole thread
    inner = (points[:, 1] >= 92) & (points[:, 1] < 128)
    assert np.abs(repaired - truth)[inner].max() < 0.5
    assert adopted[off].any() and not adopted[np.abs(points[:, 1] - 110) > 25].any()
    far = np.abs(points[:, 1] - 110) > 25
    np.testing.assert_array_equal(repaired[far], given[far])


def test_repair_disparity_computes_no_path_where_every_strip_matches(pair, monkeypatch):
    from suturekit.plugins.matchers import photometric

    def fail(*args, **kwargs):
        raise AssertionError("no stretch should need the path")

    monkeypatch.setattr(photometric, "disparity_path", fail)
    points = left_points()
    given = true_disparity(points[:, 1]) + 0.3 * np.sin(points[:, 1] / 15.0)  # tracing noise only
    repaired, adopted = photometric.repair_disparity(*pair, points, given)
    np.testing.assert_array_equal(repaired, given)
    assert not adopted.any()


def test_a_stretch_along_the_rows_takes_the_path_only_with_rows_ratio():
    from suturekit.plugins.matchers.photometric import adopt_path, disparity_path

    # a bump of 5 px in disparity along the rows, given as the straight line across it
    images, points, truth, given, _ = along_rows_case(bend=4.0)
    path = disparity_path(*images, points, given)
    inside = (points[:, 0] > 100) & (points[:, 0] < 220)
    assert np.abs(given - truth)[inside].max() > 4.5
    taken, adopted = adopt_path(points, given, path, rows_ratio=0.5)
    assert adopted[inside].any()
    assert np.abs(taken - truth)[inside].max() < 2.0 and np.abs(taken - truth)[inside].mean() < 0.5
    left_alone, none = adopt_path(points, given, path, rows_ratio=None)  # no sample there is steep
    assert not none.any()
    np.testing.assert_array_equal(left_alone, given)


def test_adopt_path_rejects_a_path_found_along_other_points(pair):
    from suturekit.plugins.matchers.photometric import adopt_path, disparity_path

    points = left_points()
    given = true_disparity(points[:, 1])
    path = disparity_path(*pair, points, given)
    with pytest.raises(ValueError, match="points"):
        adopt_path(points[:-5], given[:-5], path)


def _kink_case(steep_path_cost: float):
    """A `DisparityPath` along 101 points (x = 0..100, one sample every 2 px) whose given
    disparity is 20 px off (380 against the path's 400) over samples 15-35; the thread runs along
    the rows there but for a sharp kink at samples 23-27, where the strips match nothing well at
    the path's disparity (``steep_path_cost``) and a little better at the given one (0.7); along
    the rows the path's strips match (0.1) and the given ones do not (2)."""
    from suturekit.plugins.matchers.photometric import DisparityPath

    points = np.column_stack([np.arange(101.0), np.zeros(101)])
    index = np.arange(0, 101, 2)
    shifts = np.arange(350.0, 451.0)
    wrong = np.zeros(len(index), dtype=bool)
    wrong[15:36] = True
    steep = np.zeros(len(index), dtype=bool)
    steep[23:28] = True
    costs = np.full((len(index), len(shifts)), 2.0)
    costs[:, 50] = np.where(steep, steep_path_cost, 0.1)  # 400
    costs[steep, 30] = 0.7  # 380
    tangent = np.column_stack([np.ones(len(index)), np.where(steep, 0.8, 0.1)])
    path = DisparityPath(index=index, disparity=np.full(len(index), 400.0), cost=costs[:, 50].copy(), shifts=shifts,
                         costs=costs, arc=points[:, 0].copy(), tangent=tangent)
    given = np.full(101, 400.0)
    given[30:71] = 380.0
    return points, given, path, wrong


def test_a_kink_that_matches_nothing_leaves_the_run_to_all_its_samples():
    from suturekit.plugins.matchers.photometric import adopt_path

    points, given, path, wrong = _kink_case(steep_path_cost=1.2)
    taken, adopted = adopt_path(points, given, path)
    assert adopted[path.index[wrong]].all() and not adopted[path.index[~wrong]].any()
    np.testing.assert_allclose(taken[path.index], 400.0)  # between samples the change is interpolated
    # weighed on the kink's samples alone (as when it matches at the path: 0.5, but there worse
    # than the given one, 0.7 x 0.8 = 0.56) the run is left as it is; and with rows_ratio None
    points, given, path, _ = _kink_case(steep_path_cost=0.59)
    kept, none = adopt_path(points, given, path)
    assert not none.any()
    np.testing.assert_array_equal(kept, given)
    points, given, path, _ = _kink_case(steep_path_cost=1.2)
    kept, none = adopt_path(points, given, path, rows_ratio=None)
    assert not none.any()


# --------------------------------------------------------------------------- the far end along the rows
def ending_along_rows(view: str, end_x: float = 220.0, disparity: float = 30.0, rise: float = 0.0) -> np.ndarray:
    """A dark thread (σ 1.3 px) that comes down to row 120 and runs along it to ``end_x`` (left
    view; rising by ``rise`` px per px over its last stretch), where it stops, on the textured
    surface 1 px farther; in the right view it is ``disparity`` px to the left."""
    yy, xx = np.mgrid[0:HEIGHT, 0:WIDTH].astype(np.float64)
    x = xx + (disparity if view == "right" else 0.0)  # the left view's x of what this pixel shows
    row = 120.0 + 0.02 * np.maximum(150.0 - x, 0.0) ** 2 + rise * np.maximum(x - 150.0, 0.0)
    # the distance to the thread, across it, and past its end along it
    across = (yy - row) / np.sqrt(1 + (0.04 * np.maximum(150.0 - x, 0.0) + rise * (x > 150)) ** 2)
    past = np.maximum(x - end_x, 0.0)
    image = background(xx + (disparity - 1.0 if view == "right" else 0.0), yy)
    image -= 0.35 * np.exp(-0.5 * (across**2 + past**2) / 1.3**2) * (x > 60)
    return (np.clip(image, 0, 1) * 255).round().astype(np.uint8)


def ending_points(end_x: float = 220.0, rise: float = 0.0) -> np.ndarray:
    x = np.arange(70.0, end_x + 0.5, 1.0)
    return np.column_stack([x, 120.0 + 0.02 * np.maximum(150.0 - x, 0.0) ** 2 + rise * np.maximum(x - 150.0, 0.0)])


def test_the_far_end_along_the_rows_is_measured_where_the_line_stops():
    from suturekit.plugins.matchers.photometric import measure_end

    images = ending_along_rows("left"), ending_along_rows("right")
    points = ending_points()[:-2]  # the left trace stopped 2 px short of the end
    given = np.full(len(points), 30.0)
    given[-1] = 33.5  # the two views' traced ends paired: their errors along the thread
    measured = np.zeros(len(points), dtype=bool)
    measured[:40] = True
    out, now = measure_end(*images, points, given, measured)
    assert now[-1] and now[:-1].tolist() == measured[:-1].tolist()
    assert abs(out[-1] - 30.0) < 0.5
    np.testing.assert_array_equal(out[:-1], given[:-1])


def test_a_far_end_that_does_not_run_along_the_rows_is_left_to_the_row_crossings():
    from suturekit.plugins.matchers.photometric import measure_end

    images = ending_along_rows("left", rise=0.5), ending_along_rows("right", rise=0.5)
    points = ending_points(rise=0.5)
    given = np.full(len(points), 30.0)
    given[-1] = 33.5
    measured = np.zeros(len(points), dtype=bool)
    out, now = measure_end(*images, points, given, measured)
    np.testing.assert_array_equal(out, given)
    assert not now.any()


def test_a_far_end_without_anything_to_line_up_is_left_as_given():
    # no end inside the patch (the thread goes on past the last point) on a plain surface: a
    # shift slides the patch along the thread and every shift matches alike
    from suturekit.plugins.matchers.photometric import measure_end

    plain = np.full((HEIGHT, WIDTH), 150, np.uint8)
    plain[118:123, 60:300] = 90
    points = ending_points(end_x=200.0)
    given = np.full(len(points), 30.0)
    out, now = measure_end(plain, plain, points, given, np.zeros(len(points), dtype=bool))
    np.testing.assert_array_equal(out, given)
    assert not now.any()


def test_the_interpolated_matcher_measures_the_far_end_with_photometric_end():
    images = {"left": ending_along_rows("left"), "right": ending_along_rows("right")}
    left = ending_points()[:-2]
    right = ending_points(end_x=222.0) - np.array([30.0, 0.0])  # the right trace ran 2 px past the end
    ctx = StageContext(stage="match", view=None, rng=np.random.default_rng(0))

    def end_disparity(**params):
        out = Interpolated(Interpolated.Params(photometric=True, **params)).run(
            {"centerline": {"left": left, "right": right}, "image": images}, ctx)
        return out["left"][-1, 0] - out["right"][-1, 0]

    assert abs(end_disparity() - 26.0) < 0.5  # the traced ends paired: 4 px off
    assert abs(end_disparity(photometric_end=True) - 30.0) < 0.5
