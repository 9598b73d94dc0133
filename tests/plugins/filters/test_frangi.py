"""Frangi vesselness (Section III, eq. 5-8): agreement with scikit-image, geometry, parameters."""

from __future__ import annotations

import itertools

import cv2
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
from suturekit.framework.plugin import StageContext
from suturekit.plugins.filters import frangi
from suturekit.plugins.filters.frangi import Frangi, FrangiParams

SIGMAS = (1.0, 2.0, 3.0, 4.0)
BETA, C = 0.5, 15.0
# scikit-image differentiates twice, mirroring the image before the first derivative and the
# derivative before the second (an even extension of an odd function), while we mirror once and
# apply the whole kernel: the two differ in a band of about σ_max pixels along the border only.
BAND = int(max(SIGMAS))


@pytest.mark.parametrize("polarity", POLARITIES)
@pytest.mark.parametrize("sample", SAMPLES)
def test_matches_skimage_without_normalisation(sample, polarity):
    # gamma=0 is scikit-image's convention (no σ^γ factor); C in 8-bit grey levels.
    gray = sample_gray(sample)
    ours = frangi(gray, SIGMAS, beta=BETA, c=C, gamma=0.0, polarity=polarity)
    theirs = skimage.filters.frangi(
        gray.astype(np.float64) * 255, SIGMAS, beta=BETA, gamma=C, black_ridges=polarity == "dark"
    )
    assert correlation(interior(ours, BAND), interior(theirs, BAND)) >= 0.999


@pytest.mark.parametrize("polarity", POLARITIES)
@pytest.mark.parametrize("sample", SAMPLES)
def test_matches_skimage_with_gamma_normalisation(sample, polarity):
    # At one scale σ, σ^γ-normalised derivatives equal scikit-image's with C / σ^γ; eq. 8 is the
    # maximum of those single-scale maps.
    gray = sample_gray(sample)
    gamma = 2.0
    ours = frangi(gray, SIGMAS, beta=BETA, c=C, gamma=gamma, polarity=polarity)
    gray255 = gray.astype(np.float64) * 255
    theirs = np.max(
        [
            skimage.filters.frangi(
                gray255, [s], beta=BETA, gamma=C / s**gamma, black_ridges=polarity == "dark"
            )
            for s in SIGMAS
        ],
        axis=0,
    )
    assert correlation(interior(ours, BAND), interior(theirs, BAND)) >= 0.999


def test_border_is_the_mirrored_image():
    # Our border rule: the response near the border is that of the image mirrored across it.
    rng = np.random.default_rng(3)
    gray = cv2.GaussianBlur(rng.random((40, 50)).astype(np.float32), (0, 0), 1.5)
    pad = 20  # more than the largest kernel radius, ceil(4 * 4) = 16
    mirrored = cv2.copyMakeBorder(gray, pad, pad, pad, pad, cv2.BORDER_REFLECT)
    direct = frangi(gray, SIGMAS, gamma=2.0)
    padded = frangi(mirrored, SIGMAS, gamma=2.0)[pad:-pad, pad:-pad]
    np.testing.assert_allclose(direct, padded, atol=1e-5)


@pytest.mark.parametrize("centre", [40.0, 40.3, 40.5])
@pytest.mark.parametrize("width", [2.0, 3.0, 4.0, 6.0, 8.0])
def test_peaks_on_the_centreline(width, centre):
    image = line_image(width, centre=centre)
    response = frangi(image, SIGMAS)
    row = response[image.shape[0] // 2]
    assert abs(subpixel_peak(row) - centre) <= 0.5
    assert row.max() > 0.5


@pytest.mark.parametrize("angle", [20.0, 35.0, 60.0])
def test_peaks_on_an_oblique_centreline(angle):
    image = line_image(4.0, centre=60.2, angle_deg=angle, shape=(81, 121))
    response = frangi(image, SIGMAS)
    for y in range(30, 51, 5):
        true_x = 60.2 + np.tan(np.deg2rad(angle)) * (y - image.shape[0] / 2)
        assert abs(subpixel_peak(response[y]) - true_x) <= 0.5


def test_best_scale_grows_with_the_width():
    # With γ = 2 the scale that maximises the response to a bar of width w is σ = w / 2.
    sigmas = tuple(np.arange(1.0, 6.01, 0.5))
    best = []
    for width in (3.0, 4.0, 6.0, 8.0, 10.0):
        image = line_image(width, centre=40.0, shape=(64, 81))
        _, scale = frangi(image, sigmas, gamma=2.0, return_scale=True)
        best.append(float(scale[32, 40]))
        assert abs(best[-1] - width / 2) <= 0.5
    assert all(a < b for a, b in itertools.pairwise(best))


def test_polarity_swaps_dark_and_bright_lines():
    dark_line = line_image(4.0, centre=40.0)
    bright_line = 1.0 - dark_line
    dark_on_dark = frangi(dark_line, SIGMAS, polarity="dark")
    bright_on_bright = frangi(bright_line, SIGMAS, polarity="bright")
    np.testing.assert_allclose(dark_on_dark, bright_on_bright, atol=1e-5)
    assert dark_on_dark[32, 40] > 0.5
    # The wrong polarity sees nothing on the centreline (λ2 has the wrong sign there).
    assert frangi(dark_line, SIGMAS, polarity="bright")[32, 40] == 0.0
    assert frangi(bright_line, SIGMAS, polarity="dark")[32, 40] == 0.0


def test_accepts_every_input_kind():
    rng = np.random.default_rng(0)
    bgr8 = rng.integers(0, 256, (30, 40, 3), dtype=np.uint8)
    gray = cv2.cvtColor(bgr8, cv2.COLOR_BGR2GRAY)
    reference = frangi(gray)
    np.testing.assert_allclose(frangi(gray.astype(np.uint16) * 257), reference, atol=1e-5)
    np.testing.assert_allclose(frangi(gray / 255.0), reference, atol=1e-5)
    # BGR goes through cv2.cvtColor in float, so it matches the rounded uint8 grey only closely.
    assert correlation(frangi(bgr8), reference) > 0.99


def test_stronger_contrast_gives_a_stronger_response():
    weak, strong = (frangi(line_image(4.0, contrast=k), SIGMAS)[32, 40] for k in (0.05, 0.3))
    assert 0 < weak < strong <= 1


@pytest.mark.parametrize(
    "kwargs, key",
    [
        ({"gamma": 3.0}, "gamma"),
        ({"gamma": 0.0}, "gamma"),
        ({"gamma": -1.0}, "gamma"),
        ({"beta": -0.5}, "beta"),
        ({"beta": 0.0}, "beta"),
        ({"c": 0.0}, "c"),
        ({"sigmas": ()}, "sigmas"),
        ({"sigmas": (1.0, -2.0)}, "sigmas"),
        ({"threshold": 1.5}, "threshold"),
        ({"bogus": 1}, "bogus"),
    ],
)
def test_bad_params_name_the_key(kwargs, key):
    with pytest.raises(ValidationError) as error:
        FrangiParams(**kwargs)
    assert key in {str(part) for e in error.value.errors() for part in e["loc"]}


def test_params_defaults_are_the_papers():
    p = FrangiParams()
    assert (p.sigmas, p.beta, p.c, p.gamma, p.polarity) == (
        (1.0, 2.0, 3.0, 4.0),
        0.5,
        15.0,
        2.0,
        "dark",
    )
    assert Frangi.name == "frangi" and Frangi.kind == "filter"


@pytest.mark.parametrize(
    "kwargs",
    [
        {"gamma": 3.0},
        {"beta": 0.0},
        {"c": -1.0},
        {"sigmas": ()},
        {"sigmas": (0.0,)},
        {"polarity": "auto"},
    ],
)
def test_pure_function_rejects_bad_arguments(kwargs):
    with pytest.raises(ValueError):
        frangi(np.zeros((8, 8), np.float32), **kwargs)


def test_c_tip_sets_the_sensitivity_from_the_tips_contrast():
    p = FrangiParams(c_tip=0.5, c_min=5.0)
    assert p.sensitivity(None) == p.c  # no tip: C as given
    assert p.sensitivity(0.5) == p.c  # a clear thread (127 levels): never above C
    assert p.sensitivity(20 / 255) == pytest.approx(10.0)  # 20 levels: half of it
    assert p.sensitivity(2 / 255) == pytest.approx(5.0)  # never below c_min
    assert FrangiParams().sensitivity(20 / 255) == 15.0  # off by default (the paper's fixed C)


def test_c_tip_makes_a_faint_thread_answer_like_a_clearer_one():
    # Threads 12 and 24 grey levels darker than their background: with the paper's fixed C the
    # fainter answers far more weakly; with C following the contrast at the tip (C = 6 and 12,
    # between c_min and c) both answer alike, and the background stays quiet.
    tip = np.array([40.0, 32.0])
    context = StageContext(stage="enhance", view="left", rng=np.random.default_rng(0))

    def response(levels, **params):
        image = line_image(3.0, centre=40.0, contrast=levels / 255, background=0.6)
        return Frangi(FrangiParams(polarity="auto", **params)).run({"image": image, "tip": tip}, context)["response"]

    fixed_faint, fixed_clear = response(12), response(24)
    faint, clear = response(12, c_tip=0.5), response(24, c_tip=0.5)
    assert fixed_faint[32, 40] < 0.6 * fixed_clear[32, 40]
    assert faint[32, 40] == pytest.approx(clear[32, 40], rel=0.02)
    assert faint[32, 40] > 1.5 * fixed_faint[32, 40]
    assert faint[32, 10] < 1e-3
