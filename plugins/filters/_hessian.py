"""Scale-space Hessian shared by the Hessian-based line filters (paper Section III, eq. 3-6).

The Hessian at scale σ is the image convolved with the second derivatives of the Gaussian
G(σ) (eq. 3, 5, 6). The 2-D kernels are separable (h_xx = G''(x) G(y), h_xy = G'(x) G'(y),
h_yy = h_xxᵀ), so each entry is one `cv2.sepFilter2D` pass pair in float32.

Kernel support. The paper filters with a (3σ+1) x (3σ+1) window, a half-width of 1.5σ + 0.5;
that cuts G'' inside its lobes (they peak at √3σ), so the result would depend on the window
more than on σ. Our kernels span [-r, r] with r = ceil(4σ) (`kernel_radius`), where G'' has
fallen to 0.5 % of its peak; their taps are then corrected so their discrete moments are exact
(Σ g = 1; Σ g' = 0 and Σ x g'(x) = 1; Σ g'' = 0 and Σ x² g''(x) / 2 = 1): a constant image has
exactly zero Hessian and a quadratic one its exact second derivative, whatever the truncation.
See `gaussian_kernels` for how the taps are sampled.

Borders are mirrored (``cv2.BORDER_REFLECT``, ``dcba|abcd``), like scikit-image's default
``mode="reflect"``.

A box. Where only part of the image matters (a rectified view shows the original image in 60-75 %
of its frame, the rest being replicated border that the filter plugins zero anyway),
`multiscale_max` filters a window around the box only (`filter_window`): the box grown by the
largest scale's support (`support_radius`), its columns aligned to `SIMD_COLUMNS`. Inside the box
the result is then bit for bit the full image's: every entry at a pixel depends only on the
pixels within the support, and OpenCV's row filters treat a column alike when the window's rows
keep the image's alignment (a row's last few columns, past the last full SIMD register, are
computed by scalar code that rounds differently).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable
from typing import Annotated

import cv2
import numpy as np
from pydantic import Field
from suturekit.framework.imageops import check_box, to_gray
from suturekit.framework.plugin import FilterParams

POLARITIES = ("dark", "bright")
STRIP_ROWS = 64  # rows per strip of per-pixel arithmetic: 64 x 1920 float32 = 0.5 MB
SIMD_COLUMNS = 32  # a filter window's columns start and span multiples of this (two AVX-512 registers)

Box = tuple[int, int, int, int]  # (x0, y0, x1, y1), x1 and y1 exclusive


class HessianFilterParams(FilterParams):
    """Shared parameters of the Hessian filters: the base ones, with every scale positive."""

    sigmas: tuple[Annotated[float, Field(gt=0)], ...] = Field(
        (1.0, 2.0, 3.0, 4.0), min_length=1, description="scales σᵢ in pixels (eq. 3-5), each > 0"
    )


def as_gray(image: np.ndarray) -> np.ndarray:
    """`suturekit.framework.imageops.to_gray` of ``image``; a float32 HxW image already in
    [0, 1] (the filter plugins' input) is returned as it is, after two reductions instead of
    to_gray's clipping copies (NaN fails the range test and takes the general path)."""
    array = np.asarray(image)
    if array.dtype == np.float32 and array.ndim == 2 and array.size and array.min() >= 0 and array.max() <= 1:
        return array
    return to_gray(array)


def kernel_radius(sigma: float) -> int:
    """Half-width of the sampled Gaussian kernels at scale ``sigma``: ceil(4σ), at least 1."""
    return max(1, math.ceil(4.0 * sigma))


def _sampled_gaussian(sigma: float, radius: int) -> tuple[np.ndarray, np.ndarray]:
    """Sampled G(σ) and its derivative on [-radius, radius] (correlation taps), float64."""
    x = np.arange(-radius, radius + 1, dtype=np.float64)
    g = np.exp(-0.5 * (x / sigma) ** 2)
    g /= g.sum()
    return g, x * g / (sigma * sigma)  # correlation taps of d/dx are +x-weighted


def _fix_moments(x: np.ndarray, g: np.ndarray, d1: np.ndarray, d2: np.ndarray) -> None:
    """Make the truncated taps exact on polynomials up to degree 2, in place."""
    g /= g.sum()  # Σ g = 1: a constant stays itself
    d1 /= np.sum(x * d1)  # Σ x d1 = 1 (slope of f = x); Σ d1 = 0 by antisymmetry
    d2 -= g * d2.sum()  # Σ d2 = 0: a constant has no curvature
    d2 /= 0.5 * np.sum(x * x * d2)  # Σ x² d2 / 2 = 1 (curvature of f = x²/2)


def gaussian_kernels(sigma: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """1-D correlation kernels (g, g', g'') of G(σ) (eq. 3, 6), float32, on [-r, r], r = ceil(4σ).

    Each is the convolution of two sampled kernels at σ/√2 (the Gaussian semigroup:
    G(σ) = G(σ/√2) ∗ G(σ/√2)), so g'' = g'(σ/√2) ∗ g'(σ/√2). Unlike G'' sampled directly, which
    at σ ≈ 1 doubles its response at the Nyquist frequency through aliasing (amplifying pixel
    noise), this kernel has no response there. It is also the discretisation scikit-image uses.
    """
    radius = kernel_radius(sigma)
    half_sigma = sigma / math.sqrt(2.0)
    g_half, d_half = _sampled_gaussian(half_sigma, radius)
    g = np.convolve(g_half, g_half)[radius:-radius]
    d1 = np.convolve(d_half, g_half)[radius:-radius]
    d2 = np.convolve(d_half, d_half)[radius:-radius]
    x = np.arange(-radius, radius + 1, dtype=np.float64)
    _fix_moments(x, g, d1, d2)
    # Exact (anti)symmetry lets OpenCV fold the taps (and keeps x and y treated alike).
    g = 0.5 * (g + g[::-1])
    d1 = 0.5 * (d1 - d1[::-1])
    d2 = 0.5 * (d2 + d2[::-1])
    return g.astype(np.float32), d1.astype(np.float32), d2.astype(np.float32)


# From this scale up, derivatives are taken by finite differences of the smoothed image.
DIFFERENCES_FROM_SIGMA = 2.0
# Fourth-order central differences (exact on polynomials up to degree 4; frequency response
# within 0.3 % of the derivative's where G(σ ≥ 2) leaves any signal).
FIRST_DIFFERENCE = np.array([1.0, -8.0, 0.0, 8.0, -1.0], np.float32) / np.float32(12.0)
SECOND_DIFFERENCE = np.array([-1.0, 16.0, -30.0, 16.0, -1.0], np.float32) / np.float32(12.0)


def hessian(
    gray: np.ndarray, sigma: float, out: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Unnormalised Hessian entries (I_xx, I_xy, I_yy) of a float32 image at scale σ (eq. 4-5).

    Multiply by σ^γ for Lindeberg's γ-normalised derivatives (eq. 5); the filters fold that
    factor into their constants instead of scaling three arrays. ``out`` reuses three float32
    arrays of the image's shape.

    Below σ = 2 each entry is one pass of the Gaussian-derivative kernels (`gaussian_kernels`).
    From σ = 2 the image is smoothed once with G(σ) and the entries are fourth-order finite
    differences of the result (`FIRST_DIFFERENCE`, `SECOND_DIFFERENCE`): the same derivatives
    to about 0.5 % RMS (the differences' error grows with frequency, and G(σ ≥ 2) has removed
    the frequencies where it would show), for one long separable pass instead of three.
    """
    g, d1, d2 = gaussian_kernels(sigma)
    if out is None:
        out = (np.empty_like(gray), np.empty_like(gray), np.empty_like(gray))
    i_xx, i_xy, i_yy = out
    border = cv2.BORDER_REFLECT
    if sigma >= DIFFERENCES_FROM_SIGMA:
        smooth = cv2.sepFilter2D(gray, cv2.CV_32F, g, g, borderType=border)
        cv2.filter2D(smooth, cv2.CV_32F, SECOND_DIFFERENCE[None, :], dst=i_xx, borderType=border)
        cv2.sepFilter2D(smooth, cv2.CV_32F, FIRST_DIFFERENCE, FIRST_DIFFERENCE, dst=i_xy, borderType=border)
        cv2.filter2D(smooth, cv2.CV_32F, SECOND_DIFFERENCE[:, None], dst=i_yy, borderType=border)
        return i_xx, i_xy, i_yy
    cv2.sepFilter2D(gray, cv2.CV_32F, d2, g, dst=i_xx, borderType=border)
    cv2.sepFilter2D(gray, cv2.CV_32F, d1, d1, dst=i_xy, borderType=border)
    cv2.sepFilter2D(gray, cv2.CV_32F, g, d2, dst=i_yy, borderType=border)
    return i_xx, i_xy, i_yy


def eigen_terms(
    i_xx: np.ndarray, i_xy: np.ndarray, i_yy: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """(mean, radius) of the Hessian's eigenvalues, in closed form.

    The eigenvalues are mean ± radius with mean = (I_xx + I_yy) / 2 and
    radius = sqrt(((I_xx - I_yy) / 2)² + I_xy²) ≥ 0. Ordered by magnitude (|λ1| ≤ |λ2|),
    λ2 = mean + sign(mean)·radius and λ1 = mean - sign(mean)·radius, so λ2 has the sign of the
    mean; and λ1² + λ2² = 2 (mean² + radius²).
    """
    mean = (i_xx + i_yy) * np.float32(0.5)
    half_diff = (i_xx - i_yy) * np.float32(0.5)
    radius = np.sqrt(half_diff * half_diff + i_xy * i_xy)
    return mean, radius


def support_radius(sigma: float) -> int:
    """Half-width of the input that `hessian` reads for one pixel at scale ``sigma``: the
    kernel's radius, plus the finite differences' 2 from `DIFFERENCES_FROM_SIGMA` up."""
    return kernel_radius(sigma) + (2 if sigma >= DIFFERENCES_FROM_SIGMA else 0)


def filter_window(box: Box, shape: tuple[int, int], sigmas: Iterable[float]) -> Box:
    """The window (x0, y0, x1, y1) of an image of ``shape`` (H, W) that `multiscale_max` filters
    for ``box``: the box grown by the largest `support_radius`, clipped to the image, its first
    column and its width multiples of `SIMD_COLUMNS` (unless it reaches the image's right edge,
    which keeps the image's own alignment), so that inside the box the result is the whole
    image's, bit for bit (see the module docstring)."""
    height, width = shape
    x0, y0, x1, y1 = check_box(box, shape)
    reach = max(support_radius(s) for s in sigmas)
    left = max(0, x0 - reach) // SIMD_COLUMNS * SIMD_COLUMNS
    right = left + -(-(min(width, x1 + reach) - left) // SIMD_COLUMNS) * SIMD_COLUMNS
    return left, max(0, y0 - reach), min(width, right), min(height, y1 + reach)


def check_sigmas(sigmas: Iterable[float]) -> tuple[float, ...]:
    """The scales as a tuple of positive floats; ValueError if empty or not all positive."""
    values = tuple(float(s) for s in sigmas)
    if not values:
        raise ValueError("sigmas must name at least one scale")
    if not all(math.isfinite(s) and s > 0 for s in values):
        raise ValueError(f"every sigma must be a positive number, got {values}")
    return values


def check_polarity(polarity: str) -> str:
    if not isinstance(polarity, str) or polarity not in POLARITIES:
        raise ValueError(f"polarity must be 'dark' or 'bright', got {polarity!r}")
    return polarity


def polarity_signs(polarity, shape: tuple[int, ...]) -> tuple[str, np.ndarray | None]:
    """``polarity`` as (one polarity, per-pixel signs or None).

    A string is one polarity for the whole image. An HxW boolean array is a polarity per pixel
    (True where the thread is darker than its surroundings): then the filter runs as "dark" on
    the image multiplied, in effect, by the signs (+1 dark, -1 bright, float32) returned.
    """
    if isinstance(polarity, str):
        return check_polarity(polarity), None
    dark = np.asarray(polarity)
    if dark.shape != tuple(shape) or dark.dtype != bool:
        raise ValueError(f"a per-pixel polarity must be a boolean array of shape {tuple(shape)}, got {dark.dtype} {dark.shape}")
    return "dark", np.where(dark, np.float32(1.0), np.float32(-1.0))


NativeUpdate = Callable[[np.ndarray, np.ndarray, np.ndarray, float, np.ndarray, np.ndarray, np.ndarray | None], None]


def multiscale_max(
    gray: np.ndarray,
    sigmas: tuple[float, ...],
    response_at_scale: Callable[[np.ndarray, np.ndarray, float], np.ndarray],
    native_update: NativeUpdate | None = None,
    signs: np.ndarray | None = None,
    box: Box | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Eq. 8: the per-pixel maximum over scales of ``response_at_scale(mean, radius, sigma)``,
    and the σ that gave it (0 where the response is 0 at every scale; ties go to the smaller σ).

    ``gray`` is float32 HxW. With ``native_update(i_xx, i_xy, i_yy, sigma, best, best_scale, signs)``
    (a fused C++ loop from ``_vesselness`` that computes the same response and updates the
    maximum in place) the per-pixel work is one pass; otherwise ``response_at_scale`` runs in
    numpy on strips of rows small enough to stay in the CPU cache. ``signs`` (float32 HxW, +1
    or -1) is a per-pixel polarity: the eigenvalues' mean is multiplied by it (the Hessian of
    the negated image), so the response is that of the "dark" case where +1. ``box``
    (x0, y0, x1, y1): only the pixels inside it are computed, bit for bit as without it (see
    `filter_window`); the rest are 0.
    """
    # The Hessian ignores a constant offset: centring the image on its mean keeps float32
    # rounding of the smoothed values from leaving a response on flat regions. (The whole
    # image's mean also with a box, so that the window holds the same values.)
    gray = np.ascontiguousarray(gray, dtype=np.float32)
    centre = np.float32(gray.mean(dtype=np.float64))
    if box is None:
        return _multiscale_max(gray - centre, sigmas, response_at_scale, native_update, signs)
    x0, y0, x1, y1 = filter_window(box, gray.shape, sigmas)
    window = (slice(y0, y1), slice(x0, x1))
    found = _multiscale_max(
        gray[window] - centre, sigmas, response_at_scale, native_update,
        None if signs is None else np.ascontiguousarray(signs[window]),
    )
    bx0, by0, bx1, by1 = (int(v) for v in box)
    inside_window = (slice(by0 - y0, by1 - y0), slice(bx0 - x0, bx1 - x0))
    return (
        zero_padded(found[0][inside_window], box, gray.shape),
        zero_padded(found[1][inside_window], box, gray.shape),
    )


def zero_padded(inside: np.ndarray, box: Box, shape: tuple[int, int]) -> np.ndarray:
    """An array of ``shape`` holding ``inside`` in ``box`` (x0, y0, x1, y1) and 0 around it.
    Only the surround is zeroed (not the whole image first, then overwritten: the box is most
    of a rectified view)."""
    x0, y0, x1, y1 = check_box(box, shape)
    if inside.shape != (y1 - y0, x1 - x0):
        raise ValueError(f"the box {box} holds {y1 - y0}x{x1 - x0} pixels, got {inside.shape}")
    out = np.empty(shape, inside.dtype)
    out[:y0].fill(0)
    out[y1:].fill(0)
    out[y0:y1, :x0].fill(0)
    out[y0:y1, x1:].fill(0)
    out[y0:y1, x0:x1] = inside
    return out


def clip_unit(response: np.ndarray, box: Box | None = None) -> np.ndarray:
    """``response`` clipped to [0, 1] in place and returned; with a ``box`` (as `multiscale_max`
    was given) only inside it, the rest being `multiscale_max`'s zeros already (a 1920x1080
    view's box is some 60 % of it)."""
    if box is None:
        return np.clip(response, 0.0, 1.0, out=response)
    x0, y0, x1, y1 = check_box(box, response.shape)
    inside = response[y0:y1, x0:x1]
    np.clip(inside, 0.0, 1.0, out=inside)
    return response


def _multiscale_max(
    gray: np.ndarray,
    sigmas: tuple[float, ...],
    response_at_scale: Callable[[np.ndarray, np.ndarray, float], np.ndarray],
    native_update: NativeUpdate | None,
    signs: np.ndarray | None,
) -> tuple[np.ndarray, np.ndarray]:
    """`multiscale_max` of a centred, C-contiguous float32 image, over all of it."""
    best = np.zeros(gray.shape, np.float32)
    best_scale = np.zeros(gray.shape, np.float32)
    entries = (np.empty_like(gray), np.empty_like(gray), np.empty_like(gray))
    for sigma in sigmas:
        i_xx, i_xy, i_yy = hessian(gray, sigma, out=entries)
        if native_update is not None:
            native_update(i_xx, i_xy, i_yy, sigma, best, best_scale, signs)
            continue
        sigma_strip = np.full((STRIP_ROWS, gray.shape[1]), sigma, np.float32)
        for top in range(0, gray.shape[0], STRIP_ROWS):
            rows = slice(top, top + STRIP_ROWS)
            mean, radius = eigen_terms(i_xx[rows], i_xy[rows], i_yy[rows])
            if signs is not None:
                mean *= signs[rows]
            value = response_at_scale(mean, radius, sigma)
            better = (value > best[rows]).view(np.uint8)
            # Masked copies into the strips, in place (cv2.copyTo is several times faster
            # than np.copyto with where=).
            cv2.copyTo(value, better, best[rows])
            cv2.copyTo(sigma_strip[: len(value)], better, best_scale[rows])
    return best, best_scale
