"""Filtering a box only (`_hessian.filter_window`): inside the box the response and the scale are
the whole image's, bit for bit; outside they are 0."""

from __future__ import annotations

import importlib

import cv2
import numpy as np
import pytest
from suturekit.plugins.filters import _hessian

FUNCTIONS = {
    "frangi": importlib.import_module("suturekit.plugins.filters.frangi").frangi,
    "sato": importlib.import_module("suturekit.plugins.filters.sato").sato,
}
SIGMAS = (1.0, 1.5, 2.0, 4.0)


def textured_image(shape: tuple[int, int], seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    image = cv2.GaussianBlur(rng.random(shape).astype(np.float32), (0, 0), 1.2)
    image[:, shape[1] // 3 : shape[1] // 3 + 3] -= 0.4  # a dark line
    image[shape[0] // 2 : shape[0] // 2 + 2, :] += 0.4  # a bright one
    return np.clip(image, 0, 1)


# boxes inside, touching each edge, the whole image, a single pixel; widths that are not
# multiples of the SIMD width, so a row's scalar tail falls in different columns
BOXES = [(37, 23, 301, 211), (0, 0, 200, 150), (101, 77, 417, 300), (5, 3, 412, 297), (0, 0, 417, 300), (33, 40, 34, 41)]


@pytest.mark.parametrize("name", sorted(FUNCTIONS))
@pytest.mark.parametrize("native", [True, False], ids=["native", "numpy"])
@pytest.mark.parametrize("box", BOXES)
def test_box_equals_the_whole_image_inside_and_is_zero_outside(name, native, box):
    image = textured_image((300, 417), seed=4)
    function = FUNCTIONS[name]
    whole, whole_scale = function(image, SIGMAS, polarity="dark", return_scale=True, native=native)
    part, part_scale = function(image, SIGMAS, polarity="dark", return_scale=True, native=native, box=box)
    x0, y0, x1, y1 = box
    inside = np.zeros(image.shape, bool)
    inside[y0:y1, x0:x1] = True
    assert np.array_equal(part[inside], whole[inside])
    assert np.array_equal(part_scale[inside], whole_scale[inside])
    assert not part[~inside].any() and not part_scale[~inside].any()
    assert whole[~inside].any() or inside.all()  # the box did leave something out


@pytest.mark.parametrize("name", sorted(FUNCTIONS))
def test_box_with_per_pixel_polarity(name):
    image = textured_image((120, 203), seed=7)
    dark = np.zeros(image.shape, bool)
    dark[:, :90] = True
    box = (13, 9, 181, 101)
    whole = FUNCTIONS[name](image, SIGMAS, polarity=dark)
    part = FUNCTIONS[name](image, SIGMAS, polarity=dark, box=box)
    assert np.array_equal(part[9:101, 13:181], whole[9:101, 13:181])
    assert whole[9:101, 13:181].max() > 0.05


def test_filter_window_covers_the_support_and_keeps_the_alignment():
    reach = max(_hessian.support_radius(s) for s in SIGMAS)
    assert reach == _hessian.kernel_radius(4.0) + 2  # finite differences of the smoothed image
    assert _hessian.support_radius(1.5) == _hessian.kernel_radius(1.5)
    x0, y0, x1, y1 = _hessian.filter_window((100, 50, 180, 90), (300, 1000), SIGMAS)
    assert x0 <= 100 - reach and x1 >= 180 + reach and (y0, y1) == (50 - reach, 90 + reach)
    assert x0 % _hessian.SIMD_COLUMNS == 0 and (x1 - x0) % _hessian.SIMD_COLUMNS == 0
    # clipped to the image; at the right edge the image's own width
    assert _hessian.filter_window((3, 2, 995, 299), (300, 1000), SIGMAS) == (0, 0, 1000, 300)
    with pytest.raises(ValueError, match="box"):
        _hessian.filter_window((10, 10, 10, 20), (300, 1000), SIGMAS)
    with pytest.raises(ValueError, match="box"):
        _hessian.filter_window((10, 10, 1001, 20), (300, 1000), SIGMAS)


def test_as_gray_takes_a_clean_grey_image_as_it_is_and_converts_the_rest():
    from suturekit.framework.imageops import to_gray

    clean = textured_image((20, 30), seed=1)
    assert _hessian.as_gray(clean) is clean
    for image in (clean * 2 - 0.5, np.where(clean > 0.5, np.nan, clean).astype(np.float32),
                  (clean * 255).astype(np.uint8), clean.astype(np.float64), np.dstack([clean] * 3)):
        converted = _hessian.as_gray(image)
        assert converted.dtype == np.float32 and np.array_equal(converted, to_gray(image))


def test_clip_unit_clips_inside_the_box_only():
    values = np.linspace(-1.0, 2.0, 6 * 8, dtype=np.float32).reshape(6, 8)
    clipped = _hessian.clip_unit(values.copy(), (2, 1, 6, 4))
    inside = (slice(1, 4), slice(2, 6))
    assert np.array_equal(clipped[inside], np.clip(values[inside], 0, 1))
    outside = np.ones(values.shape, bool)
    outside[inside] = False
    assert np.array_equal(clipped[outside], values[outside])  # left as they were (multiscale_max's zeros)
    whole = values.copy()
    assert _hessian.clip_unit(whole) is whole and whole.min() == 0 and whole.max() == 1


def test_zero_padded_puts_the_box_in_zeros():
    inside = np.arange(1, 13, dtype=np.float32).reshape(3, 4)
    out = _hessian.zero_padded(inside, (2, 1, 6, 4), (6, 8))
    assert out.shape == (6, 8) and out.dtype == np.float32
    assert np.array_equal(out[1:4, 2:6], inside)
    assert np.count_nonzero(out) == inside.size  # every pixel outside the box is 0
    edge = _hessian.zero_padded(inside, (4, 3, 8, 6), (6, 8))  # touching the bottom-right corner
    assert np.array_equal(edge[3:, 4:], inside) and np.count_nonzero(edge) == inside.size
    with pytest.raises(ValueError):
        _hessian.zero_padded(inside, (2, 1, 5, 4), (6, 8))
