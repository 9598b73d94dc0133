"""Matchers: the shared contract (both plugins), then what each one promises.

Geometry here is built directly in rectified pixels: a left centreline (x(s), y(s)) and a
disparity d(s) along it give the right centreline (x(s) - d(s), y(s)), which is exactly what a
rectified pair sees. So the true partner of any left point is known.
"""
from __future__ import annotations

import numpy as np
import pytest
from pydantic import ValidationError
from suturekit.framework.errors import ReconstructionError
from suturekit.framework.plugin import Matcher, StageContext
from suturekit.plugins.matchers import interpolated as interpolated_module
from suturekit.plugins.matchers import row_equal as row_equal_module
from suturekit.plugins.matchers.interpolated import Interpolated, match_interpolated, ordered_chain
from suturekit.plugins.matchers.polyline import arc_length, row_crossings
from suturekit.plugins.matchers.row_equal import RowEqual, keypoint_indices, match_row_equal

MATCHERS = [RowEqual, Interpolated]


def rectified_pair(x, y, d, step_px: float = 1.0):
    """Sample the curve (x(u), y(u)), u in [0, 1], every ~step_px of left arc; returns the left
    and right centrelines and a function giving the true disparity at a left arc length."""
    u = np.linspace(0.0, 1.0, 20001)
    left = np.column_stack([x(u), y(u)])
    s = arc_length(left)
    n = int(np.ceil(s[-1] / step_px)) + 1
    su = np.interp(np.linspace(0.0, s[-1], n), s, u)
    left = np.column_stack([x(su), y(su)])
    right = np.column_stack([x(su) - d(su), y(su)])
    s_left = arc_length(left)
    return left, right, (lambda s_query: d(np.interp(s_query, s_left, su)))


def smooth_curve_pair():
    """A smooth steep-ish thread, disparity varying from 300 to 340 px."""
    return rectified_pair(
        x=lambda u: 700 + 150 * np.sin(2.0 * u) + 40 * u,
        y=lambda u: 200 + 500 * u,
        d=lambda u: 300 + 40 * u**2,
    )


def true_disparity_at(left_curve, true_d, points):
    """True disparity at each of ``points`` (which lie on the left centreline)."""
    s = arc_length(left_curve)
    seg = np.linalg.norm(left_curve[None, :, :] - points[:, None, :], axis=2).argmin(axis=1)
    # Project each point onto the nearest sample's neighbouring segment for its arc length.
    out = np.empty(len(points))
    for k, (p, i) in enumerate(zip(points, seg)):
        j = min(i, len(left_curve) - 2)
        a, b = left_curve[j], left_curve[j + 1]
        t = np.clip(np.dot(p - a, b - a) / np.dot(b - a, b - a), 0.0, 1.0)
        out[k] = true_d(s[j] + t * (s[j + 1] - s[j]))
    return out


def ctx() -> StageContext:
    return StageContext(stage="match", view=None, rng=np.random.default_rng(0))


# ------------------------------------------------------------------------------ the contract
@pytest.mark.parametrize("plugin", MATCHERS, ids=lambda p: p.name)
def test_every_matcher_returns_ordered_pairs_on_equal_rows(plugin):
    left, right, _ = smooth_curve_pair()
    out = plugin().run({"centerline": {"left": left, "right": right}}, ctx())
    assert set(out) == set(Matcher.outputs)
    a, b = out["left"], out["right"]
    assert a.dtype == np.float64 and b.dtype == np.float64
    assert a.ndim == 2 and a.shape[1] == 2 and a.shape == b.shape and len(a) >= 2
    assert np.all(np.abs(a[:, 1] - b[:, 1]) <= 1.0)  # same rectified row
    assert np.all(a[:, 0] - b[:, 0] > 250)  # positive disparity
    assert np.all(np.diff(a[:, 1]) > 0)  # this thread runs down the image: tip to end order kept
    assert np.allclose(a[0], left[0]) and np.allclose(a[-1], left[-1])  # the tip and the end


@pytest.mark.parametrize("plugin", MATCHERS, ids=lambda p: p.name)
def test_every_matcher_raises_when_fewer_than_two_pairs(plugin):
    left = np.array([[100.0, 10.0], [110.0, 60.0], [120.0, 110.0]])
    right = left + np.array([-40.0, 500.0])  # no row in common
    with pytest.raises(ReconstructionError) as err:
        plugin().run({"centerline": {"left": left, "right": right}}, ctx())
    assert err.value.stage == "match"


@pytest.mark.parametrize("module,plugin", [(row_equal_module, RowEqual), (interpolated_module, Interpolated)])
def test_every_matcher_module_registers_its_plugin(module, plugin):
    seen = []
    module.suturekit_register_plugins(seen.append)
    assert seen == [plugin]
    assert plugin.kind == "matcher" and issubclass(plugin, Matcher)


@pytest.mark.parametrize("plugin", MATCHERS, ids=lambda p: p.name)
def test_every_matcher_rejects_bad_params(plugin):
    with pytest.raises(ValidationError):
        plugin.Params(keypoints=1)
    with pytest.raises(ValidationError):
        plugin.Params(no_such_param=3)
    assert plugin.Params().model_dump()  # defaults validate
    for name, field in plugin.Params.model_fields.items():
        assert field.description, f"{plugin.name}.{name} has no description"


# -------------------------------------------------------------------------------- row-equal
def test_keypoint_indices_take_every_k_over_n_with_both_ends():
    idx = keypoint_indices(601, 61)
    assert idx[0] == 0 and idx[-1] == 600 and len(idx) == 61
    assert np.all(np.diff(idx) == 10)
    assert np.array_equal(keypoint_indices(5, 60), np.arange(5))


def test_row_equal_pairs_each_key_point_with_the_nearest_sample_by_row():
    left, right, true_d = smooth_curve_pair()
    a, b = match_row_equal(left, right, keypoints=60)
    assert len(a) == 60
    # Paired with SAMPLES of the right centreline (no interpolation) ...
    assert all(np.any(np.all(right == p, axis=1)) for p in b)
    # ... the nearest by row, within half a sample's row step here.
    assert np.max(np.abs(a[:, 1] - b[:, 1])) <= 0.5 * np.max(np.abs(np.diff(right[:, 1]))) + 1e-9
    d = a[:, 0] - b[:, 0]
    assert np.max(np.abs(d - true_disparity_at(left, true_d, a))) < 1.0


def test_row_equal_keeps_the_order_along_the_thread_on_a_row_crossed_twice():
    # A U-turn: rows in the lower half are crossed twice by each view's centreline.
    left, right, true_d = rectified_pair(
        x=lambda u: 500 + 300 * u, y=lambda u: 300 + 200 * np.sin(np.pi * u), d=lambda u: 250 + 60 * u
    )
    a, b = match_row_equal(left, right, keypoints=40)
    error = np.abs((a[:, 0] - b[:, 0]) - true_disparity_at(left, true_d, a))
    steep = np.abs(np.cos(np.pi * np.linspace(0, 1, len(a)))) > 0.3  # away from the flat top
    assert np.median(error[steep]) < 1.0
    assert np.max(error[steep]) < 5.0  # never the other branch (which is 60+ px off)


# ----------------------------------------------------------------------------- interpolated
def test_interpolated_is_sub_pixel_on_a_smooth_thread():
    left, right, true_d = smooth_curve_pair()
    m = match_interpolated(left, right)
    assert len(m.left) == len(left)
    assert np.array_equal(m.left[:, 1], m.right[:, 1])
    error = (m.left[:, 0] - m.right[:, 0]) - true_disparity_at(left, true_d, m.left)
    assert np.max(np.abs(error)) < 0.02
    # With key points: evenly spaced along the arc, as many as asked.
    k = match_interpolated(left, right, keypoints=25)
    assert len(k.left) == 25
    steps = np.linalg.norm(np.diff(k.left, axis=0), axis=1)
    assert np.ptp(steps) < 0.05 * steps.mean()
    s = match_interpolated(left, right, spacing_px=10.0)
    assert abs(np.linalg.norm(np.diff(s.left, axis=0), axis=1).mean() - 10.0) < 0.5


def test_interpolated_bridges_a_horizontal_run_with_interpolated_disparity():
    # Down, then 200 px along one row, then down again; the disparity changes along the flat run
    # (linearly in arc length: u is proportional to it).
    corners_x, corners_y = np.array([600.0, 650.0, 850.0, 900.0]), np.array([100.0, 300.0, 300.0, 500.0])
    knots = arc_length(np.column_stack([corners_x, corners_y]))
    knots /= knots[-1]

    def y(u):
        return np.interp(u, knots, corners_y)

    def x(u):
        return np.interp(u, knots, corners_x)

    def d(u):
        return 280.0 + 50.0 * u

    left, right, true_d = rectified_pair(x, y, d)
    m = match_interpolated(left, right)
    error = (m.left[:, 0] - m.right[:, 0]) - true_disparity_at(left, true_d, m.left)
    flat = np.abs(m.left[:, 1] - 300.0) < 1e-6
    assert flat.sum() > 150  # the run is there, and matched
    inner = flat & (m.left[:, 0] > 660) & (m.left[:, 0] < 840)  # away from the corners
    assert np.all(m.interpolated[inner]) and not np.any(m.interpolated[~flat])
    assert np.max(np.abs(error)) < 0.05
    # Plain row matching cannot tell where along the run a point is.
    a, b = match_row_equal(left, right, keypoints=len(left))
    on_run = np.abs(a[:, 1] - 300.0) < 1e-6
    row_error = (a[:, 0] - b[:, 0]) - true_disparity_at(left, true_d, a)
    assert np.max(np.abs(row_error[on_run])) > 10.0


def test_interpolated_drops_a_kink_before_bridging_a_horizontal_run_from_it():
    # The run of the test above, with a hook in the left centreline just before it (8 px of
    # points 14 px to the right, as where a trace cuts into a highlight): their row crossings
    # are 14 px off in disparity and would anchor the interpolation across the whole run.
    corners_x, corners_y = np.array([600.0, 650.0, 850.0, 900.0]), np.array([100.0, 300.0, 300.0, 500.0])
    knots = arc_length(np.column_stack([corners_x, corners_y]))
    knots /= knots[-1]
    left, right, true_d = rectified_pair(
        lambda u: np.interp(u, knots, corners_x), lambda u: np.interp(u, knots, corners_y), lambda u: 280.0 + 50.0 * u
    )
    s = arc_length(left)
    corner = np.interp(300.0 - 1e-9, left[:210, 1], s[:210])
    hooked = left.copy()
    hooked[(s >= corner - 8.0) & (s <= corner), 0] += 14.0

    def run_error(outlier_window: int) -> float:
        m = match_interpolated(hooked, right, outlier_window=outlier_window)
        on_run = np.abs(m.left[:, 1] - 300.0) < 1e-6
        error = (m.left[on_run, 0] - m.right[on_run, 0]) - true_disparity_at(left, true_d, m.left[on_run])
        return float(np.max(np.abs(error)))

    assert run_error(12) < 3.0
    assert run_error(0) > 10.0  # without the test the hook tilts the run


def test_interpolated_pairs_an_s_shape_whose_rows_cross_the_thread_twice():
    # y goes down, back up, and down again: most rows cross each centreline three times. The
    # disparity differs by tens of pixels between the branches, so a wrong pairing shows.
    left, right, true_d = rectified_pair(
        x=lambda u: 400 + 500 * u,
        y=lambda u: 300 + 400 * u - 150 * np.sin(3 * np.pi * u),
        d=lambda u: 240 + 90 * u,
    )
    rows = left[:, 1]
    crossings = np.abs(np.diff(np.sign(rows[None, :] - rows[::50, None]), axis=1)).sum(axis=1) / 2
    assert crossings.max() >= 3  # the geometry really does cross rows several times
    m = match_interpolated(left, right)
    error = (m.left[:, 0] - m.right[:, 0]) - true_disparity_at(left, true_d, m.left)
    assert len(m.left) == len(left)
    assert np.max(np.abs(error)) < 0.2
    # The right partners advance along the right centreline as the left points do (monotone).
    s_right = arc_length(right)
    idx = np.linalg.norm(right[None, :, :] - m.right[:, None, :], axis=2).argmin(axis=1)
    assert np.all(np.diff(s_right[idx]) >= -1.5)


def test_ordered_chain_prefers_the_longest_consistent_chain_over_the_first_candidate():
    # Left points 0..5; point 2 has a decoy candidate far along the right arc (s=50) that a
    # greedy "first" choice would not take but a cost-only choice would (cost 0).
    left_index = np.array([0, 1, 2, 2, 3, 4, 5])
    left_arc = left_index.astype(float)
    right_arc = np.array([0.0, 1.0, 50.0, 2.0, 3.0, 4.0, 5.0])
    disparity = np.array([10.0, 10.0, 10.0, 10.0, 10.0, 10.0, 10.0])
    cost = np.array([0.1, 0.1, 0.0, 0.1, 0.1, 0.1, 0.1])
    chain = ordered_chain(left_index, left_arc, right_arc, disparity, cost, max_disparity_step=3.0, max_disparity_slope=1.0)
    assert list(chain) == [0, 1, 3, 4, 5, 6]
    # A candidate whose disparity jumps is left out even though it keeps the order.
    disparity[4] = 40.0
    chain = ordered_chain(left_index, left_arc, right_arc, disparity, cost, max_disparity_step=3.0, max_disparity_slope=1.0)
    assert 4 not in chain and len(chain) == 5


def test_row_crossings_count_a_row_through_a_sample_once():
    zigzag = np.array([[0.0, 0.0], [1.0, 2.0], [2.0, 0.0], [3.0, 2.0]])
    arc = arc_length(zigzag)
    rows = np.array([1.0, 2.0, 0.0, 3.0])
    which, x, s = row_crossings(zigzag, arc, rows)
    assert sorted(which[which == 0].tolist()) == [0, 0, 0]  # row 1 crosses three segments
    assert np.allclose(np.sort(x[which == 0]), [0.5, 1.5, 2.5])
    assert (which == 1).sum() == 1 and np.isclose(x[which == 1][0], 1.0)  # the peak at (1, 2), once
    assert (which == 2).sum() == 2  # the start (0, 0) and the valley (2, 0); the end is not counted
    assert (which == 3).sum() == 0
    assert np.all(np.diff(s[which == 0]) != 0)


def test_interpolated_drops_a_left_overshoot_that_the_right_view_does_not_see():
    # The left tracer ran 40 px past the thread's end (straight on, down the rows); the right one
    # stopped at the end. Extrapolating the last disparity over the overshoot would add 40 px of
    # thread that only one view shows; every kept pair's right point lies on the right centreline.
    left, right, _ = smooth_curve_pair()
    direction = (left[-1] - left[-2]) / np.linalg.norm(left[-1] - left[-2])
    overshoot = left[-1] + np.arange(1, 41)[:, None] * direction
    long_left = np.vstack([left, overshoot])
    m = match_interpolated(long_left, right)
    assert m.left[-1, 1] <= left[-1, 1] + 3.0
    assert arc_length(m.left)[-1] <= arc_length(left)[-1] + 3.0
    # Without the check the overshoot is extrapolated (all of it: max_extrapolation_px is 90).
    unchecked = match_interpolated(long_left, right, max_right_offset_px=None)
    assert arc_length(unchecked.left)[-1] > arc_length(left)[-1] + 25.0


def test_interpolated_keeps_a_sound_end_that_runs_along_the_rows():
    # The thread comes down the rows, then bends and runs along row 400 for its last 80 px (as a
    # thread lying on the tissue does): no row match there, the disparity is carried on from the
    # last one, as far as max_extrapolation_px; both views show the whole stretch, and the right
    # one's trace runs on past the end, up off the row (so the two ends do not pair).
    def y(u):
        return np.where(u < 0.7, 100 + 300 * np.sin(0.5 * np.pi * u / 0.7), 400.0)

    def x(u):
        return np.where(u < 0.7, 600 + 60 * u, 642 + 80 * (u - 0.7) / 0.3)

    left, right, _ = rectified_pair(x=x, y=y, d=lambda u: 300 + 0 * u)
    right = np.vstack([right, right[-1] + np.arange(1, 21)[:, None] * np.array([0.7071, -0.7071])])
    along = int((np.abs(np.gradient(left[:, 1])) < 0.05).sum())
    assert along >= 75
    kept = match_interpolated(left, right)
    assert arc_length(kept.left)[-1] >= arc_length(left)[-1] - 3.0
    assert np.allclose(kept.left[:, 0] - kept.right[:, 0], 300.0, atol=0.5)
    short = match_interpolated(left, right, max_extrapolation_px=30.0)  # the default until 2026-12
    assert arc_length(short.left)[-1] < arc_length(left)[-1] - 40.0


def test_row_equal_does_not_pair_a_tip_off_the_rows_with_the_far_part_of_the_thread():
    # The thread rises from its tip at row 300 to row 100 and comes back down to row 320. The left
    # tip lies 1.5 rows below the right one (a detector off by a pixel or two), so its row is met
    # by the right centreline only near the far end: pairing it there, the order rule would carry
    # the error down the thread. Relative places along the arc keep it out.
    left, right, true_d = rectified_pair(
        x=lambda u: 600 + 200 * u,
        y=lambda u: 300 - 220 * np.sin(np.pi * u) + 20 * u,
        d=lambda u: 300 + 10 * u,
    )
    left = left.copy()
    left[0, 1] += 1.5
    a, b = match_row_equal(left, right, keypoints=40)
    error = (a[:, 0] - b[:, 0]) - true_disparity_at(left, true_d, a)
    assert len(a) == 39 and np.max(np.abs(error[:10])) < 0.5  # the tip is left out, the rest pairs
    assert np.median(np.abs(error)) < 0.5  # (row matching is coarse where the thread turns flat)
    c, d = match_row_equal(left, right, keypoints=40, max_arc_gap=None)  # the unguarded rule
    wrong = (c[:, 0] - d[:, 0]) - true_disparity_at(left, true_d, c)
    assert abs(wrong[0]) > 50.0  # the tip paired with the far end


def test_weak_crossings_far_from_the_interpolation_leave_it_unchanged():
    # every grazing crossing lies far beyond three standard deviations (another part of the
    # thread): nothing to pull towards, the interpolated disparities come back as they were
    disparity = np.linspace(40.0, 44.0, 9)
    interpolated = np.zeros(9, dtype=bool)
    interpolated[3:6] = True
    weak = (np.array([3, 4, 5]), np.array([90.0, 91.0, 92.0]), np.array([0.05, 0.05, 0.05]))
    out = interpolated_module._refine_with_weak_crossings(disparity, interpolated, weak, row_noise=0.01, prior_px=1.0)
    assert np.array_equal(out, disparity)
    # one within reach is used
    weak = (np.array([3, 4, 5]), np.array([90.0, 42.6, 92.0]), np.array([0.05, 0.05, 0.05]))
    out = interpolated_module._refine_with_weak_crossings(disparity, interpolated, weak, row_noise=0.01, prior_px=1.0)
    assert out[4] > disparity[4] and np.array_equal(np.delete(out, 4), np.delete(disparity, 4))
