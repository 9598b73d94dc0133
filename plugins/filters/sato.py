"""Sato's line filter (tubeness), the alternative to Frangi for the enhance stage.

The pure function `sato` works on a numpy image; the `Sato` plugin adapts it to the filter
contract of `suturekit.framework.plugin.Filter`.

Definition, as scikit-image 0.26 defines it in 2-D (Sato et al. 1998, eq. 9 and 22): at each
scale σ the σ²-normalised Hessian's largest eigenvalue, clipped at 0,

    V(σ) = σ² · max(λ_max, 0),

for a dark line (a bright line negates the image first); the result is the maximum over the
scales (as eq. 8 does for Frangi). Unlike Frangi's, this value carries the image's intensity
units, so we divide it by the largest value it can take on an image in [0, 1]: 2·e^(-1/2)/√(2π)
≈ 0.484, reached by a black bar 2σ wide on white (the positive lobes of σ²·G'' integrate to
that). The response is then in [0, 1] without depending on the image's own maximum; the few
pixels the discrete kernels push just above 1 are clipped. Because the scaling is a constant,
the result is proportional to ``skimage.filters.sato(gray, sigmas, black_ridges=...)`` on the
same [0, 1] grey image (up to the discretisation, see `_hessian`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from suturekit.framework.hookspecs import hookimpl
from suturekit.framework.plugin import Filter

from . import _vesselness
from ._hessian import HessianFilterParams, as_gray, check_sigmas, clip_unit, multiscale_max, polarity_signs

# sup of σ²·∂²(G_σ ∗ I) over images I with values in [0, 1]: the integral of (σ² G'')₊.
STRONGEST_LINE = 2.0 * math.exp(-0.5) / math.sqrt(2.0 * math.pi)


def sato(
    image: np.ndarray,
    sigmas: Sequence[float] = (1, 2, 3, 4),
    polarity: str = "dark",
    return_scale: bool = False,
    native: bool = True,
    box: tuple[int, int, int, int] | None = None,
) -> np.ndarray | tuple[np.ndarray, np.ndarray]:
    """Multiscale Sato tubeness, float32 in [0, 1] (1: a black bar 2σ wide on white).

    Parameters
    ----------
    image : HxW or HxWxC array, uint8, uint16 or float in [0, 1]; colour (BGR/BGRA) is made grey.
    sigmas : the scales σᵢ in pixels, each > 0.
    polarity : "dark" (a dark thread on a brighter background) or "bright"; or an HxW boolean
        array, a polarity per pixel (True: dark there).
    return_scale : also return the σ that gave each pixel's maximum (0 where it is 0 at all scales).
    native : compute the per-pixel response in the compiled ``_vesselness`` loop; False runs the
        numpy reference below (the same result to float32 rounding, slower).
    box : (x0, y0, x1, y1): compute only the pixels inside it (bit for bit as without it), 0
        elsewhere; None: the whole image.
    """
    sigmas = check_sigmas(sigmas)
    gray = as_gray(image)
    polarity, signs = polarity_signs(polarity, gray.shape)
    sign = np.float32(1.0 if polarity == "dark" else -1.0)

    def response_at_scale(mean: np.ndarray, radius: np.ndarray, sigma: float) -> np.ndarray:
        largest = mean * sign + radius  # λ_max of the (possibly negated) image's Hessian
        np.maximum(largest, 0.0, out=largest)
        largest *= np.float32(sigma * sigma / STRONGEST_LINE)
        return largest

    def native_update(i_xx, i_xy, i_yy, sigma: float, best: np.ndarray, best_scale: np.ndarray, signs) -> None:
        _vesselness.sato_update(i_xx, i_xy, i_yy, sigma, sigma * sigma / STRONGEST_LINE, polarity == "bright",
                                best, best_scale, signs)

    response, scale = multiscale_max(gray, sigmas, response_at_scale, native_update if native else None, signs, box)
    clip_unit(response, box)
    return (response, scale) if return_scale else response


class SatoParams(HessianFilterParams):
    """Sato has no constants of its own: the scales, polarity, threshold and potential."""


class Sato(Filter):
    """Sato tubeness over several scales (σ²-normalised largest Hessian eigenvalue)."""

    name = "sato"
    Params = SatoParams

    def enhance(self, gray: np.ndarray, polarity: str) -> tuple[np.ndarray, np.ndarray]:
        return self.enhance_thread(gray, polarity, None)

    def enhance_thread(
        self, gray: np.ndarray, polarity: str, contrast: float | None, box: tuple[int, int, int, int] | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        return sato(gray, self.params.sigmas, polarity=polarity, return_scale=True, box=box)  # type: ignore[return-value]

    def enhance_local(
        self, gray: np.ndarray, dark: np.ndarray, contrast: float | None = None, box: tuple[int, int, int, int] | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        return self.enhance_thread(gray, dark, contrast, box)  # type: ignore[arg-type]  # one pass with per-pixel signs


@hookimpl
def suturekit_register_plugins(register) -> None:
    register(Sato)
