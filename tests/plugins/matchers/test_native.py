"""The matcher's compiled loops (`_photometric`) against their definitions and the numpy paths."""
from __future__ import annotations

import cv2
import numpy as np
import pytest
from helpers.photometric_pair import left_points, render, true_disparity
from suturekit.plugins.matchers import _photometric
from suturekit.plugins.matchers.interpolated import ordered_chain
from suturekit.plugins.matchers.photometric import refine_along_rows, refine_disparity, shifted_costs, strip_costs



def cubic(t: np.ndarray) -> np.ndarray:
    """The cubic convolution kernel's four weights (a = -0.75) at fractions ``t``: (..., 4)."""
    a = -0.75
    d = np.stack([t + 1.0, t, 1.0 - t, 2.0 - t], axis=-1)
    near = ((a + 2) * d - (a + 3)) * d * d + 1
    far = ((a * d - 5 * a) * d + 8 * a) * d - 4 * a
    return np.where(d <= 1.0, near, far)


def sample_exact(image: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """``image`` (HxWxC) at (x, y) by cubic convolution with the exact weights, edges replicated,
    in float64: (..., C)."""
    h, w = image.shape[:2]
    fx, fy = np.floor(x), np.floor(y)
    wx, wy = cubic(x - fx), cubic(y - fy)
    out = 0.0
    for i in range(4):
        rows = np.clip(fy.astype(np.int64) - 1 + i, 0, h - 1)
        for j in range(4):
            cols = np.clip(fx.astype(np.int64) - 1 + j, 0, w - 1)
            out = out + (wy[..., i] * wx[..., j])[..., None] * image[rows, cols].astype(np.float64)
    return out


def exact_costs(image, points, shifts, reference, offsets=None) -> np.ndarray:
    """`shifted_costs`'s definition in float64."""
    x = points[:, None, :, 0].astype(np.float64) - shifts[:, :, None]
    if offsets is not None:
        x = x - offsets[:, None, :]
    y = np.broadcast_to(points[:, None, :, 1].astype(np.float64), x.shape)
    v = sample_exact(image, x, y)  # (N, K, P, C)
    v -= v.mean(axis=2, keepdims=True)
    return ((v - reference[:, None].astype(np.float64)) ** 2).sum(axis=(2, 3))


def strips(channels: int, seed: int = 0, n: int = 24, size: int = 35):
    rng = np.random.default_rng(seed)
    image = cv2.GaussianBlur(rng.uniform(0, 1, (90, 120, channels)).astype(np.float32), (0, 0), 1.2)
    image = image.reshape(90, 120, channels)
    centres = rng.uniform(25, 90, (n, 1, 2)) * [1.0, 0.8]
    points = (centres + rng.uniform(-5, 5, (1, size, 2))).astype(np.float32)
    reference = rng.uniform(-0.2, 0.2, (n, size, channels)).astype(np.float32)
    reference -= reference.mean(axis=1, keepdims=True)
    shifts = rng.uniform(-2, 2, (n, 1)) + np.arange(-3.0, 3.01, 0.5)[None, :]
    return image, points, shifts, reference


@pytest.mark.parametrize("channels", [1, 3])
@pytest.mark.parametrize("with_offsets", [False, True], ids=["shifts", "offsets"])
def test_shifted_costs_equal_their_definition_with_the_kernels_exact_weights(channels, with_offsets):
    image, points, shifts, reference = strips(channels)
    offsets = np.random.default_rng(5).uniform(-1.5, 1.5, points.shape[:2]) if with_offsets else None
    native = shifted_costs(image, points, shifts, reference, offsets)
    exact = exact_costs(image, points, shifts, reference, offsets)
    assert native.shape == shifts.shape and native.dtype == np.float64
    # float32 samples, double sums: about 1e-7 of the costs' size
    assert np.abs(native - exact).max() < 1e-5 * np.abs(exact).max()
    # the numpy path (cv2.remap rounds the positions to 1/32 px) agrees to its rounding
    numpy_path = shifted_costs(image, points, shifts, reference, offsets, native=False)
    assert np.abs(numpy_path - exact).max() < 2e-3 * np.abs(exact).max()
    assert np.abs(numpy_path - exact).max() > np.abs(native - exact).max()


def test_shifted_costs_replicate_the_edges():
    image, points, shifts, reference = strips(3, seed=2, n=6)
    points[..., 0] -= points[..., 0].min() + 1.5  # the strips reach past the left edge at every shift
    points[0, :, 1] = np.linspace(-2.0, 3.0, points.shape[1])  # and one past the top
    native = shifted_costs(image, points, shifts, reference)
    exact = exact_costs(image, points, shifts, reference)
    assert np.abs(native - exact).max() < 1e-5 * np.abs(exact).max()


def test_shifted_costs_do_not_depend_on_the_thread_count():
    image, points, shifts, reference = strips(3, seed=3, n=200)
    args = (image, points, None, shifts, reference)
    one = _photometric.shifted_ssd(*args, 1)
    assert np.array_equal(one, _photometric.shifted_ssd(*args, 2))
    assert np.array_equal(one, _photometric.shifted_ssd(*args, 7))


def test_the_least_cost_lies_at_the_true_shift():
    """A strip sampled from a shifted copy of the image matches it best at that shift."""
    image, points, _, _ = strips(3, seed=4, n=10)
    true_shift = 1.25
    left = cv2.warpAffine(image, np.float32([[1, 0, true_shift], [0, 1, 0]]), (image.shape[1], image.shape[0]),
                          flags=cv2.INTER_CUBIC, borderMode=cv2.BORDER_REPLICATE)
    reference = sample_exact(left, points[..., 0].astype(np.float64), points[..., 1].astype(np.float64)).astype(np.float32)
    reference -= reference.mean(axis=1, keepdims=True)
    shifts = np.tile(np.arange(-3.0, 3.01, 0.25), (len(points), 1))
    costs = shifted_costs(image, points, shifts, reference)
    assert np.all(shifts[np.arange(len(points)), costs.argmin(axis=1)] == true_shift)


def test_shifted_costs_reject_mismatched_shapes():
    image, points, shifts, reference = strips(3, n=4)
    with pytest.raises(ValueError, match="shifts"):
        _photometric.shifted_ssd(image, points, None, shifts[:3], reference, 1)
    with pytest.raises(ValueError, match="reference"):
        _photometric.shifted_ssd(image, points, None, shifts, reference[:, :5], 1)
    with pytest.raises(ValueError, match="offsets"):
        _photometric.shifted_ssd(image, points, np.zeros((4, 3)), shifts, reference, 1)
    with pytest.raises(ValueError, match="points"):
        _photometric.shifted_ssd(image, points[..., :1], None, shifts, reference, 1)


@pytest.mark.parametrize("seed", range(6))
def test_the_native_ordered_chain_is_numpys_bit_for_bit(seed):
    rng = np.random.default_rng(seed)
    n = 400
    left_index = np.sort(rng.integers(0, 150, n))  # several candidates at many left points
    left_arc = left_index * 1.7 + rng.uniform(0, 0.01, n)
    right_arc = np.sort(rng.uniform(0, 260, n)) + rng.normal(0, 20, n)
    disparity = 40 + np.cumsum(rng.normal(0, 0.4, n)) + rng.normal(0, 3, n) * (rng.random(n) < 0.2)
    cost = np.round(rng.uniform(0, 1, n), 1)  # ties among equal costs
    args = (left_index, left_arc, right_arc, disparity, cost)
    native = ordered_chain(*args, max_disparity_step=2.0, max_disparity_slope=0.5)
    reference = ordered_chain(*args, max_disparity_step=2.0, max_disparity_slope=0.5, native=False)
    assert len(native) > 20
    assert np.array_equal(native, reference)


@pytest.fixture(scope="module")
def pair() -> tuple[np.ndarray, np.ndarray]:
    return render("left"), render("right")


def test_refine_disparity_native_and_numpy_agree(pair):
    points = left_points()
    wandering = true_disparity(points[:, 1]) + 0.6 * np.sin(points[:, 1] / 15.0) + 5.0 * (np.abs(points[:, 1] - 120) < 12)
    native, measured = refine_disparity(*pair, points, wandering, wide_search_px=12.0)
    numpy_path, measured_numpy = refine_disparity(*pair, points, wandering, wide_search_px=12.0, native=False)
    assert np.array_equal(measured, measured_numpy)
    assert np.abs(native - numpy_path).max() < 2e-3
    rows, looked = refine_along_rows(*pair, points, native, measured)
    rows_numpy, looked_numpy = refine_along_rows(*pair, points, native, measured, native=False)
    assert np.array_equal(looked, looked_numpy) and np.abs(rows - rows_numpy).max() < 2e-3


def test_strip_costs_native_and_numpy_agree(pair):
    points = left_points()[::4]
    tangent = np.gradient(points, axis=0)
    tangent /= np.linalg.norm(tangent, axis=1, keepdims=True)
    shifts = np.tile(np.arange(20.0, 61.0), (len(points), 1))
    native = strip_costs(*pair, points, tangent, shifts)
    numpy_path = strip_costs(*pair, points, tangent, shifts, native=False)
    assert np.abs(native - numpy_path).max() < 2e-3 * np.abs(numpy_path).max()
    truth = true_disparity(points[:, 1])
    assert np.abs(shifts[0][native.argmin(axis=1)] - truth).max() <= 1.0
