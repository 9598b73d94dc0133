"""The potential image P̃ = P + w that every solver marches over (paper eq. 9-10); speed = 1/P̃.

Two forms, both from the filter response T in [0, 1] (eq. 8):

- ``"boundary"``, eq. 10 as printed: P = (s·‖∇T‖ + ξ)^(-4). Fast where T changes, i.e. on the
  thread's two edges, slow on its centreline and on the background (‖∇T‖ by central
  differences, one-sided at the image border).
- ``"ridge"`` (the default): P = (s·T + ξ)^(-4). Fast where T is high, so the front runs along
  the centreline, where T peaks, rather than along the edges.

Either way P̃ = P + w with the constant w of eq. 9, so P̃ ≥ w and P̃ > 0 everywhere.

Defaults (also those of `FilterParams`): s = 10, ξ = 0.1, w = 0.1. They are set by two ratios
(scaling s and ξ together, with w by ξ^(-4), changes nothing but the unit of time):

- s/ξ = 100 makes the low end steep: already at T = 0.05 a pixel is ~1300x faster than the
  background (T = 0, cost ξ^(-4) = 10⁴), so a faint thread still guides the front;
- w caps the fast end: above T ≈ 0.3 the cost is within 1.1·w, so the whole dynamic range is
  (ξ^(-4) + w) / ((s + ξ)^(-4) + w) ≈ 10⁵. Without the cap, (1 + s/ξ)^4 ≈ 10⁸: then
  scikit-fmm already leaves some pixels NaN (seen from 10⁶ up), for a small gain.

Measured with scikit-fmm on 28 synthetic scenes (`suturekit.framework.synth`, 640x360, every
scenario; `bench/potential.py`): the area the front has swept when it reaches the thread's far
end, per thread pixel (lower is better; about the thread's width is ideal), geometric mean over
the scenes: 16.9 for these defaults (range 10⁵, every arrival time finite), 15.1 for w = 10⁻³
(range 10⁷, 38 pixels left NaN), 26.5 for s = 1, ξ = 0.1, w = 10⁻³ (range 1.5·10⁴, a worst
scene 3x worse), 19.0 for the boundary form with s = 10, w = 10⁻³.
"""

from __future__ import annotations

import numpy as np

from .imageops import check_box

FORMS = ("boundary", "ridge")
DEFAULT_S = 10.0
DEFAULT_XI = 0.1
DEFAULT_W = 0.1
STRIP_ROWS = 32  # rows computed at a time: 32 x 1920 float64 = 0.5 MB


def potential_image(
    response: np.ndarray,
    form: str = "ridge",
    s: float = DEFAULT_S,
    xi: float = DEFAULT_XI,
    w: float = DEFAULT_W,
    box: tuple[int, int, int, int] | None = None,
) -> np.ndarray:
    """The potential P̃ (eq. 9-10) of a response map T, float64 HxW, finite and > 0.

    ``response`` is clipped to [0, 1] (NaN counts as 0). ``s`` > 0 is the gain, ``xi`` > 0 the
    offset ξ and ``w`` ≥ 0 the constant cost of eq. 9. ``box`` (x0, y0, x1, y1), x1 and y1
    exclusive: the response outside it counts as 0 (a filter that computed the box only), so
    only the box is computed and the rest takes the potential of T = 0 (the ridge form; the
    boundary form, whose gradient reaches across the box's edge, computes the whole image).
    """
    if form not in FORMS:
        raise ValueError(f"form must be one of {FORMS}, got {form!r}")
    if not s > 0:
        raise ValueError(f"s must be > 0, got {s}")
    if not xi > 0:
        raise ValueError(f"xi must be > 0, got {xi}")
    if not w >= 0:
        raise ValueError(f"w must be >= 0, got {w}")
    t = np.asarray(response)
    if t.ndim != 2:
        raise ValueError(f"expected an HxW response, got shape {t.shape}")
    if form == "boundary":
        if box is not None:
            t = _outside_zeroed(t, box)
        return _cost(gradient_magnitude(_clipped(t)), s, xi, w)
    height, width = t.shape
    x0, y0, x1, y1 = (0, 0, width, height) if box is None else check_box(box, t.shape)
    out = np.empty(t.shape, np.float64)
    if box is not None:  # T = 0 around the box
        background = _cost(np.zeros((1, 1)), s, xi, w)[0, 0]
        out[:y0].fill(background)
        out[y1:].fill(background)
        out[y0:y1, :x0].fill(background)
        out[y0:y1, x1:].fill(background)
    # a few rows at a time, so the arithmetic's passes run in the CPU cache
    for top in range(y0, y1, STRIP_ROWS):
        rows = slice(top, min(top + STRIP_ROWS, y1))
        out[rows, x0:x1] = _cost(_clipped(t[rows, x0:x1]), s, xi, w)
    return out


def _clipped(response: np.ndarray) -> np.ndarray:
    """A float64 copy of ``response`` clipped to [0, 1], NaN as 0 (fmax drops NaN, ±inf clip to
    the ends)."""
    t = np.array(response, dtype=np.float64)
    np.fmax(t, 0.0, out=t)
    np.fmin(t, 1.0, out=t)
    return t


def _cost(feature: np.ndarray, s: float, xi: float, w: float) -> np.ndarray:
    """(s·feature + ξ)^-4 + w (eq. 9-10), in place on ``feature`` (float64)."""
    # base^-4 as 1 / (base²)², in place: several times faster than a float power
    base = feature
    base *= s
    base += xi
    np.multiply(base, base, out=base)
    np.multiply(base, base, out=base)
    np.reciprocal(base, out=base)
    base += w
    return base


def _outside_zeroed(response: np.ndarray, box: tuple[int, int, int, int]) -> np.ndarray:
    x0, y0, x1, y1 = check_box(box, response.shape)
    out = np.zeros(response.shape, np.float64)
    out[y0:y1, x0:x1] = response[y0:y1, x0:x1]
    return out


def gradient_magnitude(field: np.ndarray) -> np.ndarray:
    """‖∇T‖ by central differences (one-sided at the border; 0 along an axis of length 1)."""
    gradients = [
        np.gradient(field, axis=a) if field.shape[a] > 1 else np.zeros_like(field) for a in (0, 1)
    ]
    return np.hypot(gradients[0], gradients[1])
