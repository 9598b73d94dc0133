"""Sato tubeness: agreement with scikit-image, its [0, 1] scaling, geometry, parameters."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
import skimage.filters
from helpers.filter_images import (
    POLARITIES,
    SAMPLES,
    correlation,
    interior,
    line_image,
    sample_gray,
    subpixel_peak,
)
from pydantic import ValidationError
from suturekit.plugins.filters import sato
from suturekit.plugins.filters.sato import STRONGEST_LINE, Sato, SatoParams

SIGMAS = (1.0, 2.0, 3.0, 4.0)
BAND = int(
    max(SIGMAS)
)  # border band where scikit-image's two-pass mirroring differs (see test_frangi)


@pytest.mark.parametrize("polarity", POLARITIES)
@pytest.mark.parametrize("sample", SAMPLES)
def test_matches_skimage(sample, polarity):
    gray = sample_gray(sample)
    ours = sato(gray, SIGMAS, polarity=polarity)
    theirs = skimage.filters.sato(gray.astype(np.float64), SIGMAS, black_ridges=polarity == "dark")
    assert correlation(interior(ours, BAND), interior(theirs, BAND)) >= 0.999
    # Ours is theirs divided by one constant: the least-squares slope between them is 1.
    a, b = interior(ours, BAND).astype(np.float64), interior(theirs / STRONGEST_LINE, BAND)
    assert np.sum(a * b) / np.sum(b * b) == pytest.approx(1.0, abs=0.01)


@pytest.mark.parametrize("sigma", [3.0, 4.0, 6.0])
def test_black_bar_two_sigma_wide_on_white_is_one(sigma):
    image = line_image(2 * sigma, centre=40.0, contrast=1.0, background=1.0)
    value = sato(image, (sigma,))[32, 40]
    assert 0.97 <= value <= 1.0


@pytest.mark.parametrize("centre", [40.0, 40.3, 40.5])
@pytest.mark.parametrize("width", [2.0, 4.0, 8.0])
def test_peaks_on_the_centreline(width, centre):
    image = line_image(width, centre=centre)
    row = sato(image, SIGMAS)[image.shape[0] // 2]
    assert abs(subpixel_peak(row) - centre) <= 0.5


def test_best_scale_grows_with_the_width():
    sigmas = tuple(np.arange(1.0, 6.01, 0.5))
    best = []
    for width in (3.0, 4.0, 6.0, 8.0, 10.0):
        _, scale = sato(line_image(width, centre=40.0), sigmas, return_scale=True)
        best.append(float(scale[32, 40]))
        assert abs(best[-1] - width / 2) <= 0.5
    assert all(a < b for a, b in itertools.pairwise(best))


def test_polarity_swaps_dark_and_bright_lines():
    dark_line = line_image(4.0, centre=40.0)
    bright_line = 1.0 - dark_line
    np.testing.assert_allclose(
        sato(dark_line, polarity="dark"), sato(bright_line, polarity="bright"), atol=1e-5
    )
    assert sato(dark_line, polarity="dark")[32, 40] > 0.2
    # The wrong polarity's largest eigenvalue is the one along the line, 0 up to rounding.
    assert sato(dark_line, polarity="bright")[32, 40] < 1e-6


@pytest.mark.parametrize(
    "kwargs, key",
    [({"sigmas": ()}, "sigmas"), ({"sigmas": (0.0,)}, "sigmas"), ({"beta": 0.5}, "beta")],
)
def test_bad_params_name_the_key(kwargs, key):
    with pytest.raises(ValidationError) as error:
        SatoParams(**kwargs)
    assert key in {str(part) for e in error.value.errors() for part in e["loc"]}


def test_plugin_identity():
    assert Sato.name == "sato" and Sato.kind == "filter" and Sato.Params is SatoParams


@pytest.mark.parametrize("kwargs", [{"sigmas": ()}, {"sigmas": (-1.0,)}, {"polarity": "grey"}])
def test_pure_function_rejects_bad_arguments(kwargs):
    with pytest.raises(ValueError):
        sato(np.zeros((8, 8), np.float32), **kwargs)
