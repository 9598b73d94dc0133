"""The compiled per-pixel loops (``_vesselness``) against the numpy formulas they follow, and the
finite-difference Hessian (σ ≥ 2) against the Gaussian-derivative kernels."""

from __future__ import annotations

import importlib

import cv2
import numpy as np
import pytest
from helpers.filter_images import line_image
from suturekit.plugins.filters import _hessian, _vesselness

frangi_module = importlib.import_module("suturekit.plugins.filters.frangi")
sato_module = importlib.import_module("suturekit.plugins.filters.sato")
FUNCTIONS = {"frangi": frangi_module.frangi, "sato": sato_module.sato}


def textured_image(shape=(96, 131), seed=3) -> np.ndarray:
    """Noise smoothed a little, with a dark and a bright line across it: every case of the
    eigenvalue signs appears."""
    rng = np.random.default_rng(seed)
    image = cv2.GaussianBlur(rng.random(shape).astype(np.float32), (0, 0), 1.2)
    image[:, 40:43] -= 0.4
    image[60:62, :] += 0.4
    return image


@pytest.mark.parametrize("name", sorted(FUNCTIONS))
@pytest.mark.parametrize("polarity", ["dark", "bright"])
@pytest.mark.parametrize("image", [textured_image(), line_image(3.0, angle_deg=20.0)], ids=["texture", "line"])
def test_native_equals_numpy_reference(name, polarity, image):
    function = FUNCTIONS[name]
    sigmas = (1.0, 1.5, 2.0, 3.0)
    native, native_scale = function(image, sigmas, polarity=polarity, return_scale=True)
    reference, reference_scale = function(image, sigmas, polarity=polarity, return_scale=True, native=False)
    assert native.dtype == reference.dtype == np.float32
    assert np.abs(native - reference).max() <= 1e-6
    assert reference.max() > 0.05  # something to compare
    # the scale can differ only where two scales give the same value to float rounding
    differ = native_scale != reference_scale
    assert differ.mean() < 1e-3
    if differ.any():
        assert np.abs(native - reference)[differ].max() <= 1e-6


def test_native_rejects_mismatched_arrays():
    a = np.zeros((4, 5), np.float32)
    with pytest.raises(ValueError, match="same shape"):
        _vesselness.sato_update(a, a, np.zeros((5, 4), np.float32)[:4], 1.0, 1.0, False, a.copy(), a.copy())
    with pytest.raises(TypeError):  # float64 outputs are not converted silently (they would not update)
        _vesselness.sato_update(a, a, a, 1.0, 1.0, False, np.zeros((4, 5)), a.copy())


@pytest.mark.parametrize("sigma", [2.0, 3.0, 4.0])
def test_difference_hessian_matches_derivative_kernels(sigma):
    image = textured_image((160, 170), seed=5)
    fast = [a.copy() for a in _hessian.hessian(image, sigma)]
    g, d1, d2 = _hessian.gaussian_kernels(sigma)
    border = cv2.BORDER_REFLECT
    exact = (cv2.sepFilter2D(image, cv2.CV_32F, d2, g, borderType=border),
             cv2.sepFilter2D(image, cv2.CV_32F, d1, d1, borderType=border),
             cv2.sepFilter2D(image, cv2.CV_32F, g, d2, borderType=border))
    inner = (slice(20, -20), slice(20, -20))
    for a, b in zip(fast, exact):
        error = np.sqrt(np.mean((a[inner] - b[inner]) ** 2)) / np.sqrt(np.mean(b[inner] ** 2))
        assert error < 0.015  # on this noise texture; about 0.5 % on rendered scenes


def test_difference_hessian_is_exact_on_a_quadratic():
    y, x = np.mgrid[0:60, 0:70].astype(np.float64)
    image = (0.002 * (x - 35) ** 2 + 0.001 * (x - 35) * (y - 30) - 0.003 * (y - 30) ** 2 + 0.5).astype(np.float32)
    i_xx, i_xy, i_yy = _hessian.hessian(image, 2.0)
    inner = (slice(15, -15), slice(15, -15))
    assert np.allclose(i_xx[inner], 0.004, atol=2e-5)
    assert np.allclose(i_xy[inner], 0.001, atol=2e-5)
    assert np.allclose(i_yy[inner], -0.006, atol=2e-5)


@pytest.mark.parametrize("name", sorted(FUNCTIONS))
def test_per_pixel_polarity_picks_each_pixels_own(name):
    function = FUNCTIONS[name]
    image = textured_image()
    dark = np.zeros(image.shape, bool)
    dark[:, :60] = True  # the dark line at x = 40-42 lies in the dark half, the bright one crosses both
    sigmas = (1.0, 2.0, 3.0)
    local, local_scale = function(image, sigmas, polarity=dark, return_scale=True)
    as_dark, scale_dark = function(image, sigmas, polarity="dark", return_scale=True)
    as_bright, scale_bright = function(image, sigmas, polarity="bright", return_scale=True)
    assert np.abs(local - np.where(dark, as_dark, as_bright)).max() <= 1e-6
    assert np.array_equal(local_scale, np.where(dark, scale_dark, scale_bright))
    reference = function(image, sigmas, polarity=dark, native=False)
    assert np.abs(local - reference).max() <= 1e-6
    with pytest.raises(ValueError, match="boolean array"):
        function(image, sigmas, polarity=dark[:10])
