"""Frangi's vesselness filter, as the paper uses it (Section III, eq. 2-8).

The pure function `frangi` works on a numpy image; the `Frangi` plugin adapts it to the filter
contract of `suturekit.framework.plugin.Filter`.

Definition (per scale σ, eq. 5-7; then the maximum over scales, eq. 8). With the Hessian H(σ)
of the image, scaled by σ^γ (eq. 5), and its eigenvalues ordered |λ1| ≤ |λ2|:

    T(σ) = 0                                              if λ2 ≤ 0
         = exp(-R_b² / (2β²)) · (1 - exp(-S² / (2C²)))    otherwise,
    R_b = λ1 / λ2,  S = sqrt(λ1² + λ2²).

The printed eq. 7 writes S = sqrt(λ1 + λ2); Frangi's definition [33], which we follow, has the
squares (the Frobenius norm of H). A dark thread on a brighter background curves the intensity
upwards across it, so its λ2 is positive; "bright" polarity negates the image, so it keeps
pixels with λ2 > 0 of the negated image. (The paper writes λ2 < 0 for the zero case; at λ2 = 0,
a flat image, R_b is undefined and we give 0.)

Range. Both factors lie in [0, 1], so T does too, without normalising by the image's maximum
(which would make a fixed mask threshold mean different things on different images).

Units of C. Intensities are measured in 8-bit grey levels (0-255) whatever the input's dtype
(uint16 and float images are rescaled), so the paper's constants (β = 0.5, C = 15, γ = 2, the
defaults of Kroon's widely used implementation on 0-255 images) keep their meaning.

Relation to scikit-image 0.26. ``skimage.filters.frangi(image, sigmas, beta=β, gamma=C,
black_ridges=polarity == "dark")`` computes the same eq. 7 in 2-D (its ``alpha`` only acts in
3-D) but without scale normalisation, on the image's own intensity units, and with ``gamma=None``
meaning C = half the largest S at the first scale. Hence, for an image ``img8`` in 0-255,
``frangi(img8, sigmas, beta, c, gamma=0)`` ≈ ``skimage.filters.frangi(img8, sigmas, beta=beta,
gamma=c)``; and at one scale σ, our γ-normalised filter equals skimage's with
``gamma = c / σ**γ`` (R_b does not depend on the scaling, S grows by σ^γ). Its Hessian uses the
same Gaussian derivatives, discretised differently (see `_hessian`).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from pydantic import Field
from suturekit.framework.hookspecs import hookimpl
from suturekit.framework.plugin import Filter

from . import _vesselness
from ._hessian import HessianFilterParams, as_gray, check_sigmas, clip_unit, multiscale_max, polarity_signs

GREY_LEVELS = 255.0  # C is expressed in 8-bit grey levels
TINY = np.float32(1e-30)


def frangi(
    image: np.ndarray,
    sigmas: Sequence[float] = (1, 2, 3, 4),
    beta: float = 0.5,
    c: float = 15.0,
    gamma: float = 2.0,
    polarity: str = "dark",
    return_scale: bool = False,
    native: bool = True,
    box: tuple[int, int, int, int] | None = None,
) -> np.ndarray | tuple[np.ndarray, np.ndarray]:
    """Multiscale Frangi vesselness T (eq. 5-8), float32 in [0, 1].

    Parameters
    ----------
    image : HxW or HxWxC array, uint8, uint16 or float in [0, 1]; colour (BGR/BGRA) is made grey.
    sigmas : the scales σᵢ in pixels (eq. 3-5), each > 0.
    beta : β, the sensitivity to R_b = λ1/λ2, i.e. to blob-like rather than line-like shapes.
    c : C, the sensitivity to the structure strength S, in 8-bit grey levels.
    gamma : γ of the σ^γ derivative normalisation (eq. 5), 0 ≤ γ < 3 (the paper: 0 < γ < 3;
        0 turns normalisation off, as in scikit-image).
    polarity : "dark" (a dark thread on a brighter background, the paper's case) or "bright"; or
        an HxW boolean array, a polarity per pixel (True: dark there), for a thread that crosses
        backgrounds brighter and darker than itself (`suturekit.framework.imageops.local_polarity`).
    return_scale : also return the σ that gave each pixel's maximum (0 where T is 0 at all scales).
    native : compute the per-pixel response in the compiled ``_vesselness`` loop (one pass per
        scale); False runs the numpy formulas below, the reference it follows (same result to
        float32 rounding, several times slower).
    box : (x0, y0, x1, y1), x1 and y1 exclusive: compute only the pixels inside it (the same
        values as without it, bit for bit; `suturekit.plugins.filters._hessian.filter_window`),
        0 elsewhere. None: the whole image.
    """
    sigmas = check_sigmas(sigmas)
    if not beta > 0:
        raise ValueError(f"beta must be > 0, got {beta}")
    if not c > 0:
        raise ValueError(f"c must be > 0, got {c}")
    if not 0 <= gamma < 3:
        raise ValueError(f"gamma must be in [0, 3), got {gamma}")

    gray = as_gray(image)
    polarity, signs = polarity_signs(polarity, gray.shape)
    blob_gain = np.float32(-1.0 / (2.0 * beta * beta))

    def response_at_scale(mean: np.ndarray, radius: np.ndarray, sigma: float) -> np.ndarray:
        # On [0, 1] intensities with unnormalised derivatives, S·255·σ^γ is the paper's S: fold
        # both factors into C instead of scaling the Hessian. (mean, radius) are fresh strips,
        # so the arithmetic below reuses them in place.
        c_eff = c / (GREY_LEVELS * sigma**gamma)
        structure_gain = np.float32(-1.0 / (c_eff * c_eff))
        if polarity == "bright":
            np.negative(mean, out=mean)
        # Where mean > 0: λ2 = mean + radius > 0 and λ1 = mean - radius, R_b = λ1 / λ2.
        # (Elsewhere the clamped denominator keeps the ratio finite or ±inf, never NaN, and
        # the λ2 ≤ 0 pixels are zeroed at the end.)
        blobness = mean - radius
        denominator = mean + radius
        np.maximum(denominator, TINY, out=denominator)
        with np.errstate(divide="ignore", over="ignore"):
            blobness /= denominator
            blobness *= blobness
            blobness *= blob_gain
        np.exp(blobness, out=blobness)
        # 1 - exp(-S²/(2C²)) with S² = λ1² + λ2² = 2 (mean² + radius²).
        structure = mean * mean
        radius *= radius
        structure += radius
        structure *= structure_gain
        np.expm1(structure, out=structure)
        blobness *= structure
        np.negative(blobness, out=blobness)
        blobness *= mean > 0  # λ2 ≤ 0: not a thread of this polarity
        return blobness

    def native_update(i_xx, i_xy, i_yy, sigma: float, best: np.ndarray, best_scale: np.ndarray, signs) -> None:
        c_eff = c / (GREY_LEVELS * sigma**gamma)
        _vesselness.frangi_update(i_xx, i_xy, i_yy, sigma, float(blob_gain), -1.0 / (c_eff * c_eff),
                                  polarity == "bright", best, best_scale, signs)

    response, scale = multiscale_max(gray, sigmas, response_at_scale, native_update if native else None, signs, box)
    clip_unit(response, box)
    return (response, scale) if return_scale else response


class FrangiParams(HessianFilterParams):
    beta: float = Field(
        0.5, gt=0, description="β: sensitivity to R_b = λ1/λ2, blob versus line (eq. 7)"
    )
    c: float = Field(
        15.0,
        gt=0,
        description="C: sensitivity to the structure strength S, in 8-bit grey levels (eq. 7)",
    )
    gamma: float = Field(
        2.0, gt=0, lt=3, description="γ of the σ^γ derivative normalisation, 0 < γ < 3 (eq. 5)"
    )
    c_tip: float = Field(
        0.0, ge=0, le=10,
        description="if > 0, C follows the thread: at most this fraction of its contrast at the tip (grey levels), at least c_min, never above c; a faint thread in a dark scene answers as strongly as a clear one (0: C fixed, the paper's)",
    )
    c_min: float = Field(5.0, gt=0, description="the smallest C that c_tip may set (grey levels)")

    def sensitivity(self, contrast: float | None) -> float:
        """C for a thread of ``contrast`` at the tip (grey units in [0, 1]; see ``c_tip``)."""
        if self.c_tip <= 0 or contrast is None:
            return self.c
        return float(min(self.c, max(self.c_min, self.c_tip * GREY_LEVELS * contrast)))


class Frangi(Filter):
    """Frangi vesselness over several scales (Section III, eq. 2-8), the paper's filter."""

    name = "frangi"
    Params = FrangiParams

    def enhance(self, gray: np.ndarray, polarity: str) -> tuple[np.ndarray, np.ndarray]:
        return self.enhance_thread(gray, polarity, None)

    def enhance_thread(
        self, gray: np.ndarray, polarity: str, contrast: float | None, box: tuple[int, int, int, int] | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        p = self.params
        return frangi(  # type: ignore[return-value]
            gray, p.sigmas, beta=p.beta, c=p.sensitivity(contrast), gamma=p.gamma, polarity=polarity,  # type: ignore[attr-defined]
            return_scale=True, box=box,
        )

    def enhance_local(
        self, gray: np.ndarray, dark: np.ndarray, contrast: float | None = None, box: tuple[int, int, int, int] | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        return self.enhance_thread(gray, dark, contrast, box)  # type: ignore[arg-type]  # one pass with per-pixel signs


@hookimpl
def suturekit_register_plugins(register) -> None:
    register(Frangi)
