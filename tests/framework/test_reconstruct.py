"""Reconstruction: eq. 23 through Q, the truth-fed accuracy of both matchers, outliers,
smoothing, degenerate input.

The accuracy tests feed the TRUTH centrelines (no image processing) of synthetic scenes from
`suturekit.framework.synth` (its fast ``layout_scene``: the scene's calibration and truth.json
without rendering the pictures) and of the rig in tests/helpers/stereo_rig.py. Each view's
centreline is resampled on its own, every pixel of its own arc, as a tracer would deliver it, so
no sample of one view corresponds to a sample of the other by construction.
"""
from __future__ import annotations

import numpy as np
import pytest
from helpers.stereo_rig import (
    curve_length,
    densify_for_pixels,
    make_calibration,
    project,
    random_thread,
    resample_by_arc,
)
from pydantic import ValidationError
from scipy.spatial import cKDTree
from suturekit.framework.calibration import Calibration
from suturekit.framework.errors import ReconstructionError
from suturekit.framework.reconstruct import (
    ReconstructParams,
    _theil_sen_at,
    polyline_length,
    reconstruct,
    robust_disparity_outliers,
    triangulate,
    ladder_weights,
)
from suturekit.framework.stereo import Rectification
from suturekit.framework.synth import SCENARIOS, layout_scene
from suturekit.plugins.matchers.interpolated import match_interpolated
from suturekit.plugins.matchers.polyline import arc_length
from suturekit.plugins.matchers.row_equal import match_row_equal


def resample_every_px(points: np.ndarray, step: float = 1.0) -> np.ndarray:
    s = arc_length(points)
    t = np.linspace(0.0, s[-1], int(np.ceil(s[-1] / step)) + 1)
    return np.column_stack([np.interp(t, s, points[:, k]) for k in range(2)])


def generator_case(seed: int):
    """(rectification, left, right rectified centrelines, truth points mm, truth length mm)."""
    scenario = SCENARIOS[seed % len(SCENARIOS)]
    layout = layout_scene(seed, scenario, (50.0, 80.0, 100.0)[seed % 3])
    truth = layout.truth()
    rect = Rectification.from_calibration(layout.rig.calibration())
    left = resample_every_px(rect.to_rect(np.asarray(truth["left"]["centerline_px"]), "left"))
    right = resample_every_px(rect.to_rect(np.asarray(truth["right"]["centerline_px"]), "right"))
    return rect, left, right, np.asarray(truth["points_mm"]), float(truth["length_mm"])


def rig_case(seed: int):
    calib = make_calibration()
    rect = Rectification.from_calibration(calib)
    curve = random_thread(seed, length_mm=90.0)
    dense = densify_for_pixels(curve, calib, 0.5)
    left = resample_every_px(rect.to_rect(project(calib, dense, "left"), "left"))
    right = resample_every_px(rect.to_rect(project(calib, dense, "right"), "right"))
    return rect, left, right, curve, curve_length(curve)


def errors(points_mm, length_mm, truth_points, truth_length):
    tree = cKDTree(resample_by_arc(truth_points, 20 * len(truth_points)))
    shape = tree.query(points_mm)[0]
    return 100.0 * (length_mm - truth_length) / truth_length, float(shape.mean())


CASES = [("synth", s) for s in (0, 3, 4, 8, 12)] + [("rig", s) for s in (1, 5)]


@pytest.mark.parametrize("source,seed", CASES, ids=[f"{s}-{n}" for s, n in CASES])
def test_truth_centrelines_give_the_length_within_02_percent(source, seed):
    rect, left, right, truth_points, truth_length = (generator_case if source == "synth" else rig_case)(seed)
    m = match_interpolated(left, right)
    points, length = reconstruct(m.left, m.right, rect)
    length_error, shape_error = errors(points, length, truth_points, truth_length)
    a, b = match_row_equal(left, right, keypoints=60)
    row_points, row_length = reconstruct(a, b, rect)
    row_length_error, row_shape_error = errors(row_points, row_length, truth_points, truth_length)
    print(
        f"{source} seed {seed}: interpolated {length_error:+.3f}% / {shape_error:.4f} mm; "
        f"row-equal(60) {row_length_error:+.3f}% / {row_shape_error:.4f} mm"
    )
    assert abs(length_error) <= 0.2
    assert shape_error <= 0.05
    # The paper's matcher, measured beside it (printed with -s): the nearest sample by row and
    # no help on flat stretches, so coarser, but not lost.
    assert abs(row_length_error) <= 5.0 and row_shape_error <= 0.5
    # The points come back in the left camera's frame, tip first.
    assert np.linalg.norm(points[0] - truth_points[0]) < 0.3
    assert np.linalg.norm(points[-1] - truth_points[-1]) < 0.3


def test_triangulation_is_eq_23_in_the_rectified_frame():
    calib = make_calibration()
    rect = Rectification.from_calibration(calib)
    f, b = rect.focal_px, rect.baseline_mm
    cx, cy = rect.P1[0, 2], rect.P1[1, 2]
    rng = np.random.default_rng(0)
    u, v, d = rng.uniform(0, 1900, 50), rng.uniform(0, 1000, 50), rng.uniform(200, 800, 50)
    X = triangulate(np.column_stack([u, v, d]), rect)
    Z = f * b / d  # eq. 23, with the principal point made explicit
    assert np.allclose(X[:, 2], Z)
    assert np.allclose(X[:, 0], (u - cx) * Z / f)
    assert np.allclose(X[:, 1], (v - cy) * Z / f)


def exact_matches():
    rect, left, right, truth_points, truth_length = rig_case(1)
    m = match_interpolated(left, right)
    return rect, m.left.copy(), m.right.copy(), truth_points, truth_length


def test_outliers_are_removed_before_the_curve_is_fitted():
    rect, left, right, truth_points, truth_length = exact_matches()
    n = len(left)
    bad = [n // 5, n // 2, (3 * n) // 4]
    right[bad, 0] -= 25.0  # a wild disparity (25 px is about 10 mm in depth here)
    right[n // 3, 1] += 6.0  # off its row: not on one epipolar line
    polyline = ReconstructParams(polyline=True)
    points, length = reconstruct(left, right, rect, polyline)
    assert len(points) == n - 4
    length_error, shape_error = errors(points, length, truth_points, truth_length)
    assert abs(length_error) < 0.2 and shape_error < 0.02
    # Without the outlier tests those points would have cost far more.
    loose = ReconstructParams(polyline=True, max_disparity_jump_px=1000, max_row_difference_px=1000)
    _, loose_length = reconstruct(left, right, rect, loose)
    assert loose_length > truth_length * 1.2


def test_smoothing_removes_the_length_that_noise_adds():
    rect, left, right, _, truth_length = exact_matches()
    rng = np.random.default_rng(7)
    noisy_left = left + rng.normal(0, 0.2, left.shape)
    noisy_right = right + rng.normal(0, 0.2, right.shape)
    noisy_right[:, 1] = noisy_left[:, 1]
    _, raw = reconstruct(noisy_left, noisy_right, rect, ReconstructParams(polyline=True))
    _, smoothed = reconstruct(noisy_left, noisy_right, rect)
    assert raw > truth_length * 1.1  # zig-zags add length ...
    assert abs(smoothed - truth_length) < 0.01 * truth_length  # ... the spline takes it away
    _, fixed = reconstruct(noisy_left, noisy_right, rect, ReconstructParams(smoothing_px=8.0))
    assert abs(fixed - truth_length) < 0.015 * truth_length
    _, discrepancy = reconstruct(noisy_left, noisy_right, rect, ReconstructParams(noise_px=0.2))
    assert abs(discrepancy - truth_length) < 0.03 * truth_length


def test_curve_options_on_exact_matches():
    rect, left, right, _, truth_length = exact_matches()
    for params in (ReconstructParams(smoothing=False), ReconstructParams(polyline=True), ReconstructParams(smoothing_px=3.0)):
        points, length = reconstruct(left, right, rect, params)
        assert points.shape == (len(left), 3) and points.dtype == np.float64
        assert abs(length - truth_length) < 0.002 * truth_length


def test_degenerate_geometry_raises_reconstruction_errors():
    rect, left, right, _, _ = exact_matches()
    with pytest.raises(ReconstructionError, match="positive disparity") as err:
        reconstruct(right, left, rect)  # the views swapped: every disparity negative
    assert err.value.stage == "reconstruct"
    with pytest.raises(ReconstructionError, match="need 5"):
        reconstruct(left[:3], right[:3], rect)
    with pytest.raises(ReconstructionError, match="pairs"):
        reconstruct(left, right[:-1], rect)
    same = np.repeat(left[:1], 20, axis=0), np.repeat(right[:1], 20, axis=0)
    with pytest.raises(ReconstructionError, match="survive"):
        reconstruct(*same, rect)
    with pytest.raises(ReconstructionError):
        reconstruct(np.full((10, 2), np.nan), np.full((10, 2), np.nan), rect)


def test_params_are_validated():
    with pytest.raises(ValidationError):
        ReconstructParams(min_matches=1)
    with pytest.raises(ValidationError):
        ReconstructParams(smoothing_px=0.1)
    with pytest.raises(ValidationError):
        ReconstructParams(smoothing_px="much")
    with pytest.raises(ValidationError):
        ReconstructParams(unknown=1)
    assert ReconstructParams(smoothing_px="auto").smoothing_px == "auto"
    for name, field in ReconstructParams.model_fields.items():
        assert field.description, name


def test_polyline_length():
    assert polyline_length(np.array([[0, 0, 0], [3, 4, 0], [3, 4, 12]], float)) == pytest.approx(17.0)
    assert polyline_length(np.zeros((1, 3))) == 0.0


def test_an_ideal_parallel_rig_reconstructs_a_straight_thread_exactly():
    K = np.array([[800.0, 0, 319.5], [0, 800.0, 239.5], [0, 0, 1]])
    calib = Calibration((640, 480), K, np.zeros((1, 5)), K.copy(), np.zeros((1, 5)), np.eye(3), np.array([[-50.0], [0], [0]]))
    rect = Rectification.from_calibration(calib, alpha=0.0)
    ends = np.array([[-20.0, -15.0, 180.0], [25.0, 20.0, 230.0]])
    line = ends[0] + np.linspace(0, 1, 400)[:, None] * (ends[1] - ends[0])
    left = rect.to_rect(project(calib, line, "left"), "left")
    right = rect.to_rect(project(calib, line, "right"), "right")
    points, length = reconstruct(left, right, rect)
    assert length == pytest.approx(np.linalg.norm(ends[1] - ends[0]), rel=1e-4)
    assert np.abs(points - line).max() < 1e-3


def test_robust_disparity_outliers_find_a_bad_run_and_keep_the_good_points_beside_it():
    arc = np.arange(80.0)
    disparity = 300.0 + 0.2 * arc
    bad = np.zeros(80, dtype=bool)
    bad[40:47] = True  # seven matches 12 px off: a kink in one view
    disparity[bad] += 12.0
    first = robust_disparity_outliers(arc, disparity, 6, 3.0)
    assert np.all(first[bad])
    assert np.any(first[~bad])  # beside the run, half the neighbours are bad: the line tilts
    second = robust_disparity_outliers(arc, disparity, 6, 3.0, second_look=True)
    assert np.array_equal(second, bad)
    assert not robust_disparity_outliers(arc, 300.0 + 0.2 * arc, 6, 3.0, second_look=True).any()


def test_an_unsettled_ladder_skips_the_light_steps_only_for_noisy_dense_centrelines():
    ladder = np.log([2.0, 3.0, 4.0, 6.0, 8.0, 12.0, 16.0, 24.0])
    # noise: the length falls steeply at first; 3 -> 4 happens to be flatter than 12 -> 16 and 16 -> 24 are
    noisy = [0.012, 0.007, 0.019, 0.017, 0.022, 0.010, 0.008]
    dense = ladder_weights(noisy, dense=True)
    assert dense.sum() == pytest.approx(1.0)
    assert dense[:5].sum() < 0.01 and np.argmax(dense) == 6  # the flattest step from 12 px on
    assert 12.0 < np.exp(dense @ ladder) < 16.0
    sparse = ladder_weights(noisy, dense=False)  # sparse keypoints: the flattest step of all
    assert np.argmax(sparse) == 1 and np.exp(sparse @ ladder) < 0.5 * np.exp(dense @ ladder)
    # a clean thread whose bends shrink from the start: the flattest step, wherever it is
    clean = [0.002, 0.0015, 0.005, 0.004, 0.006, 0.004, 0.003]
    assert np.argmax(ladder_weights(clean, dense=True)) == 1


def test_the_ladder_settles_softly_and_exact_data_at_once():
    ladder = np.log([2.0, 3.0, 4.0, 6.0, 8.0, 12.0, 16.0, 24.0])
    exact = [1e-7, 1e-7, 1e-6, 1e-6, 2e-6, 4e-6, 8e-6]
    assert np.exp(ladder_weights(exact, dense=True) @ ladder) == pytest.approx(2.0, rel=1e-3)
    # a step just under or just over 0.1 % gives nearly the same smoothing, not 3 or 16 px
    under = [0.006, 0.00095, 0.004, 0.004, 0.003, 0.0025, 0.002]
    over = [0.006, 0.00105, 0.004, 0.004, 0.003, 0.0025, 0.002]
    h_under, h_over = (np.exp(ladder_weights(c, dense=True) @ ladder) for c in (under, over))
    assert abs(np.log(h_under / h_over)) < 0.1
    assert 3.0 < h_under < 16.0


def test_a_ladder_rung_without_a_length_never_settles():
    ladder = np.log([2.0, 3.0, 4.0, 6.0, 8.0, 12.0, 16.0, 24.0])
    weights = ladder_weights([np.nan, 0.0005, 0.003, 0.004, 0.003, 0.0025, 0.002], dense=True)
    assert np.isfinite(weights).all() and weights.sum() == pytest.approx(1.0)
    assert weights[0] == 0.0 and np.argmax(weights) == 1
    nothing = ladder_weights([np.nan] * 7, dense=False)
    assert np.isfinite(nothing).all() and nothing.sum() == pytest.approx(1.0)
    assert np.isfinite(np.exp(nothing @ ladder))


def test_theil_sen_lines_take_the_nanmedian_path_only_where_a_slope_is_missing():
    rng = np.random.default_rng(3)
    s = np.sort(rng.normal(size=(20, 8)), axis=1) * 30.0
    d = rng.normal(size=(20, 8)) * 5.0
    at = rng.normal(size=20)
    a, b = np.triu_indices(8, k=1)
    slope = np.nanmedian((d[:, b] - d[:, a]) / (s[:, b] - s[:, a]), axis=1)
    expected = np.median(d - slope[:, None] * s, axis=1) + slope * at
    assert np.array_equal(_theil_sen_at(s, d, at), expected)  # the fast path: the same numbers
    s[0, 1] = s[0, 0]  # two neighbours at one arc position: that slope is left out
    keep = ~((a == 0) & (b == 1))
    slope0 = np.median((d[0, b[keep]] - d[0, a[keep]]) / (s[0, b[keep]] - s[0, a[keep]]))
    assert _theil_sen_at(s, d, at)[0] == pytest.approx(np.median(d[0] - slope0 * s[0]) + slope0 * at[0])


def test_a_thread_whose_depth_swings_along_it_is_not_reconstructed():
    # 9201 0002-noise, learned tip: the right view's tip on clutter 345 px off, its trace paired
    # with the left thread's gave disparities that swing, depths of 0.47-8.6 m, "8291 mm"
    from suturekit.framework.reconstruct import stretch

    rect, left, right, truth, _ = exact_matches()
    points, _ = reconstruct(left, right, rect)
    assert 1.0 <= stretch(points) < 1.5
    flat = np.array([[0.0, 0.0, 100.0], [10.0, 0.0, 100.0], [20.0, 0.0, 100.0]])
    assert stretch(flat) == pytest.approx(1.0)
    deep = np.array([[0.0, 0.0, 100.0], [0.0, 0.0, 200.0], [0.0, 0.0, 300.0]])  # along one ray
    assert stretch(deep) > 1e6
    swing = right.copy()
    swing[:, 0] += 0.45 * (left[:, 0] - right[:, 0]) * np.sin(np.linspace(0.0, 12 * np.pi, len(right)))
    with pytest.raises(ReconstructionError, match="times as long as its course at one depth") as err:
        reconstruct(left, swing, rect, ReconstructParams(max_disparity_jump_px=1e6))
    assert err.value.stage == "reconstruct"
    _, length = reconstruct(left, swing, rect, ReconstructParams(max_disparity_jump_px=1e6, max_stretch=0))
    assert length > 4 * polyline_length(truth)  # what the check refuses
