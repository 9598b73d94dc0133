"""The potential image P̃ = P + w that every solver marches over (paper eq. 9-10); speed = 1/P̃.

Two forms, both from the filter response T in [0, 1] (eq. 8):

- ``"boundary"``, eq. 10 as printed: P = (s·‖∇T‖ + ξ)^(-4). Fast where T changes, i.e. on the
  thread's two edges, slow on its centreline and on the background (‖∇T‖ by central
  differences, one-sided at the image border).
- ``"ridge"`` (the default): P = (s·T + ξ)^(-4). Fast where T is high, so the front runs along
  the centreline, where T peaks, rather than along the edges.

Either way P̃ = P + w with the constant w of eq. 9, so P̃ ≥ w and P̃ > 0 everywhere.

Defaults (also those of `FilterParams`): s = 1, ξ = 0.1, w = 1e-3. Off the thread (T = 0) the
ridge cost is ξ^(-4) = 10⁴; on a strong thread (T = 1) it is (1.1)^(-4) ≈ 0.68, so the whole
dynamic range is ((s + ξ)/ξ)^4 ≈ 1.5·10⁴: a thread pixel at T = 0.5 is ~1300x faster than
background, yet arrival times across a 2000-pixel image stay far from float64's limits and the
solver's neighbour updates keep their precision. A larger s/ξ makes the low end steeper
(weak texture responses speed up more) and the range grows as (s/ξ)^4 (s = 10 gives 10⁸).
"""

from __future__ import annotations

import numpy as np

FORMS = ("boundary", "ridge")
DEFAULT_S = 1.0
DEFAULT_XI = 0.1
DEFAULT_W = 1e-3


def potential_image(
    response: np.ndarray,
    form: str = "ridge",
    s: float = DEFAULT_S,
    xi: float = DEFAULT_XI,
    w: float = DEFAULT_W,
) -> np.ndarray:
    """The potential P̃ (eq. 9-10) of a response map T, float64 HxW, finite and > 0.

    ``response`` is clipped to [0, 1] (NaN counts as 0). ``s`` > 0 is the gain, ``xi`` > 0 the
    offset ξ and ``w`` ≥ 0 the constant cost of eq. 9.
    """
    if form not in FORMS:
        raise ValueError(f"form must be one of {FORMS}, got {form!r}")
    if not s > 0:
        raise ValueError(f"s must be > 0, got {s}")
    if not xi > 0:
        raise ValueError(f"xi must be > 0, got {xi}")
    if not w >= 0:
        raise ValueError(f"w must be >= 0, got {w}")
    t = np.asarray(response, dtype=np.float64)
    if t.ndim != 2:
        raise ValueError(f"expected an HxW response, got shape {t.shape}")
    t = np.clip(np.nan_to_num(t, nan=0.0, posinf=1.0, neginf=0.0), 0.0, 1.0)

    if form == "ridge":
        feature = t
    else:
        feature = gradient_magnitude(t)
    base = s * feature + xi
    return base**-4 + w


def gradient_magnitude(field: np.ndarray) -> np.ndarray:
    """‖∇T‖ by central differences (one-sided at the border; 0 along an axis of length 1)."""
    gradients = [
        np.gradient(field, axis=a) if field.shape[a] > 1 else np.zeros_like(field) for a in (0, 1)
    ]
    return np.hypot(gradients[0], gradients[1])
