"""Arrival-time maps by fast marching (paper Section IV-A and IV-B, eq. 11-21, Algorithm 1).

`arrival_time` solves the Eikonal equation ``|∇M| = P̃ = 1 / speed`` (eq. 12) from one or more
source pixels (``M = 0`` there), so ``M(p)`` is the minimal action of eq. 11: the least integral
of the potential P̃ over the paths from the sources to ``p``. The marching runs in C++
(``_fmm.cpp``, with the GIL released) over a 4-ary heap with decrease-key.

Schemes
-------
``"fmm"``
    The paper's FMM: 4 neighbours, eq. 13-14 solved as in Algorithm 1 (first order). With
    ``order=2``, eq. 19 replaces eq. 14 on an axis whose two upwind neighbours are frozen and
    monotone (``M₂ ≤ M₁``). Its first-order result equals scikit-fmm's ``travel_time(order=1)``.
``"mfmm"``
    Hassouna and Farag's multistencil FMM (eq. 15-21, Table I): the cross stencil (spacing 1)
    and the 45° rotated stencil (spacing √2) over the 8 neighbours, each second order along a
    direction whose two upwind neighbours are frozen and monotone (eq. 19, C = 3/2), first order
    otherwise. Each stencil's equation ``Σ_ζ (C_ζ/Δ_ζ)² max(M - M_ζ, 0)² = P̃²`` (eq. 18, 20) is
    solved exactly with the upwind-term dropping rule (terms are added in order of increasing
    ``M_ζ`` and a term whose ``M_ζ`` is not below the root so far is dropped), so the
    discriminant of eq. 21 is never negative. (Table I's second-order entries do not follow from
    eq. 18-19 as printed; the C++ source derives the coefficients.)

Combining the two stencils (``combine``, mfmm only)
---------------------------------------------------
``"min"``
    The paper's: the smaller of the two stencils' solutions.
``"quadratic"``
    Kroon's msfm2d: the axis terms plus the half-weighted (1/Δ² = 1/2) diagonal terms in one
    quadratic equal to 2 P̃², then the smaller of that and the cross stencil's solution.
``"aligned"`` (the default)
    The solution of the stencil whose directions lie closer to the front's normal, estimated
    from the cross stencil's slopes: the rotated one when the normal is more than 27.4° from the
    nearest axis. Near a point source the one-sided differences of eq. 19 overestimate the slope
    (so underestimate M) by an amount that grows with the angle between the stencil's directions
    and the normal, and 27.4° is where the two stencils' errors cross. "min" picks the stencil
    that underestimates most, which makes it the least accurate second-order choice.

Measured against the exact times on 512x512 (source at (170, 263), speed 1 + 1e-9·noise, and
1 + k·x with k = 2/512; mean / max absolute error in pixels of unit-speed time):

    ======================================  =================  =================
    solver                                  perturbed unit     linear gradient
    ======================================  =================  =================
    scikit-fmm order 1                      1.063 / 1.883      0.571 / 1.203
    scikit-fmm order 2                      0.188 / 0.329      0.109 / 0.199
    fmm order 2                             0.188 / 0.329      0.109 / 0.199
    mfmm order 2, min                       0.249 / 0.461      0.155 / 0.279
    mfmm order 2, quadratic                 0.155 / 0.196      0.090 / 0.116
    mfmm order 2, aligned (default)         0.031 / 0.071      0.018 / 0.036
    mfmm order 2, aligned, source_radius=0  0.048 / 0.107      0.032 / 0.068
    ======================================  =================  =================

(All mfmm rows but the last use the default ``source_radius=2``; `bench/solvers.py` prints the
same table at 1920x1080 together with the timings.)

Marching
--------
Whenever a pixel freezes, each trial neighbour's time is solved again from all its frozen
neighbours and replaced by that latest solution (Algorithm 1, lines 6-8), but never set below the
time just frozen: pixels freeze in order of time, so stopping early (``stop_mask``, ``max_time``)
leaves exactly the later pixels at inf. On an exact tie between the two sides of a direction the
one with the smaller eq. 19 value is used, so a transposed image gives the transposed map
(exactly, where no two pixels freeze at the same time: pixels of equal time freeze in row-major
order, and at second order that order can decide whether a pixel's second neighbour along a
direction is frozen when the pixel's time is last solved; a constant speed field has such ties,
a camera image practically never).

Sources
-------
Near a point source M is not smooth and eq. 19's one-sided differences are not second order;
most of a point-source map's error is made within its first pixels. With ``source_radius = r``
the (2r+1)² block of pixels around each source is given the travel time along the straight
segment from the source (P̃ interpolated bilinearly and integrated by the trapezoidal rule; exact
for a constant speed) and frozen before the march starts. The default is 2 for "mfmm" and 0 for
"fmm" (the paper's Algorithm 1 as printed).
"""

from __future__ import annotations

import math

import numpy as np

from . import _fmm

SCHEMES = ("fmm", "mfmm")
COMBINES = ("min", "quadratic", "aligned")
DEFAULT_COMBINE = "aligned"
#: the seeded block's half-width around each source, per scheme, when ``source_radius`` is None
DEFAULT_SOURCE_RADIUS = {"fmm": 0, "mfmm": 2}
MAX_SOURCE_RADIUS = 64
#: speeds outside this range would overflow the squared times and slownesses of eq. 20
SPEED_RANGE = (1e-100, 1e100)

_SCHEME_CODES = {"fmm": 0, "mfmm": 1}
_COMBINE_CODES = {"min": 0, "quadratic": 1, "aligned": 2}
_NUMERIC_KINDS = "iuf"  # signed and unsigned integers, floats (not bool, complex, object, str)


def arrival_time(
    speed: np.ndarray,
    sources: np.ndarray,
    *,
    scheme: str = "mfmm",
    order: int = 2,
    combine: str = DEFAULT_COMBINE,
    stop_mask: np.ndarray | None = None,
    max_time: float | None = None,
    source_radius: int | None = None,
) -> np.ndarray:
    """The arrival time M from ``sources`` over ``speed`` (eq. 11-12), float64 HxW.

    Parameters
    ----------
    speed
        HxW speed ``1 / P̃`` (eq. 9-10), finite and > 0; any real dtype and memory layout.
    sources
        (N, 2) or (2,) pixel positions (x, y), rounded to the nearest pixel; M = 0 there.
    scheme
        "fmm" (eq. 13-14, Algorithm 1) or "mfmm" (eq. 15-21); see the module docstring.
    order
        1 or 2 (eq. 19 where the two upwind neighbours on a side are frozen and monotone).
    combine
        How "mfmm" combines its two stencils: "aligned" (default, the most accurate), "min" (the
        paper's) or "quadratic" (Kroon's msfm2d). Ignored by "fmm".
    stop_mask
        Optional bool HxW: stop once every pixel of it is frozen (vacuously at once if empty).
    max_time
        Optional limit >= 0: stop once the next pixel would be later than it.
    source_radius
        Half-width of the block around each source seeded with straight-segment times; None
        takes `DEFAULT_SOURCE_RADIUS` for the scheme (2 for "mfmm", 0 for "fmm").

    Returns
    -------
    The arrival times; inf where the front never arrived (pixels not frozen when marching
    stopped early).

    Raises
    ------
    ValueError
        On a speed that is not a real 2-D array, is empty, or holds NaN, inf or values <= 0 (or
        outside `SPEED_RANGE`, far beyond any potential of eq. 10); on
        sources that are empty, not (N, 2), not finite or outside the image; on a stop_mask of
        another shape; on an unknown scheme, order or combine, or a negative max_time.
    """
    return march_speed(
        _as_speed(speed), sources, scheme=scheme, order=order, combine=combine, stop_mask=stop_mask,
        max_time=max_time, source_radius=source_radius,
    )


def march_speed(
    field: np.ndarray,
    sources: np.ndarray,
    *,
    scheme: str = "mfmm",
    order: int = 2,
    combine: str = DEFAULT_COMBINE,
    stop_mask: np.ndarray | None = None,
    max_time: float | None = None,
    source_radius: int | None = None,
) -> np.ndarray:
    """`arrival_time` over a speed already checked: C-contiguous float64, finite and within
    `SPEED_RANGE` (`_as_speed`, or `check_speed_extremes` where the caller knows its extremes),
    so the map is not scanned again. Everything else is checked as `arrival_time` does."""
    pixels = _as_source_pixels(sources, field.shape)
    scheme_code, combine_code = _check_scheme(scheme, order, combine)
    radius = _check_source_radius(source_radius, scheme)
    mask = None if stop_mask is None else _as_stop_mask(stop_mask, field.shape)
    limit = _check_max_time(max_time)
    time, _frozen, _heap_peak = _fmm.march(
        field, pixels, scheme_code, int(order), combine_code, radius, mask, limit
    )
    return time


def _as_speed(speed: np.ndarray) -> np.ndarray:
    array = np.asarray(speed)
    if array.dtype.kind not in _NUMERIC_KINDS:
        raise ValueError(f"speed must be a real numeric array, got dtype {array.dtype}")
    if array.ndim != 2:
        raise ValueError(
            f"speed must be 2-D (H, W), got {array.ndim} dimensions (shape {array.shape})"
        )
    if array.size == 0:
        raise ValueError(f"speed must not be empty, got shape {array.shape}")
    array = np.ascontiguousarray(array, dtype=np.float64)
    # two reductions instead of boolean temporaries: NaN makes min NaN, inf makes max inf
    return check_speed_extremes(array, array.min(), array.max())


def check_speed_extremes(array: np.ndarray, low: float, high: float) -> np.ndarray:
    """``array`` (a float64 speed map) if its smallest and largest values, ``low`` and ``high``
    (NaN when it holds NaN), are finite, > 0 and within `SPEED_RANGE`; else ValueError saying
    which pixels are not."""
    if not (low > 0 and high < math.inf):
        _raise_bad_speed(array)
    if not (SPEED_RANGE[0] <= low and high <= SPEED_RANGE[1]):
        raise ValueError(
            f"speed must lie within [{SPEED_RANGE[0]:g}, {SPEED_RANGE[1]:g}] (squared times must "
            f"not overflow), got values in [{low:g}, {high:g}]; rescale it (times scale inversely)"
        )
    return array


def _raise_bad_speed(array: np.ndarray) -> None:
    for what, bad in (
        ("NaN", np.isnan(array)),
        ("inf", np.isinf(array)),
        ("<= 0", array <= 0),
    ):
        if bad.any():
            y, x = np.unravel_index(int(np.argmax(bad)), array.shape)
            count = int(bad.sum())
            raise ValueError(
                f"speed must be finite and > 0: {count} pixel(s) {what}, "
                f"the first at (x={x}, y={y}) is {array[y, x]!r}"
            )


def _as_source_pixels(sources: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    points = np.asarray(sources)
    if points.dtype.kind not in _NUMERIC_KINDS:
        raise ValueError(f"sources must be real numbers, got dtype {points.dtype}")
    if points.shape == (2,):
        points = points[None, :]
    if points.ndim != 2 or points.shape[1] != 2:
        raise ValueError(
            f"sources must be (N, 2) or (2,) positions (x, y), got shape {points.shape}"
        )
    if len(points) == 0:
        raise ValueError("sources is empty: give at least one (x, y)")
    points = points.astype(np.float64)
    if not np.isfinite(points).all():
        raise ValueError(
            f"sources must be finite, got {points[~np.isfinite(points).all(axis=1)][0]}"
        )
    pixels = np.floor(points + 0.5).astype(np.int64)  # nearest pixel, halves rounded up
    height, width = shape
    outside = (
        (pixels[:, 0] < 0) | (pixels[:, 0] >= width) | (pixels[:, 1] < 0) | (pixels[:, 1] >= height)
    )
    if outside.any():
        i = int(np.argmax(outside))
        raise ValueError(
            f"source {i} at (x={points[i, 0]:g}, y={points[i, 1]:g}) is outside the "
            f"{width}x{height} image (x in [-0.5, {width - 0.5}), y in [-0.5, {height - 0.5}))"
        )
    return np.ascontiguousarray(pixels)


def _as_stop_mask(stop_mask: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    mask = np.asarray(stop_mask)
    if mask.dtype.kind not in "biu":
        raise ValueError(f"stop_mask must be a bool (or integer 0/1) array, got dtype {mask.dtype}")
    if mask.shape != shape:
        raise ValueError(f"stop_mask must have the shape of speed {shape}, got {mask.shape}")
    if mask.dtype != np.bool_:
        mask = mask != 0
    return np.ascontiguousarray(mask).view(np.uint8)


def _check_scheme(scheme: str, order: int, combine: str) -> tuple[int, int]:
    if scheme not in _SCHEME_CODES:
        raise ValueError(f"scheme must be one of {', '.join(SCHEMES)}, got {scheme!r}")
    if isinstance(order, bool) or order not in (1, 2):
        raise ValueError(f"order must be 1 or 2, got {order!r}")
    if combine not in _COMBINE_CODES:
        raise ValueError(f"combine must be one of {', '.join(COMBINES)}, got {combine!r}")
    return _SCHEME_CODES[scheme], _COMBINE_CODES[combine]


def _check_source_radius(source_radius: int | None, scheme: str) -> int:
    if source_radius is None:
        return DEFAULT_SOURCE_RADIUS[scheme]
    if isinstance(source_radius, bool) or not float(source_radius).is_integer():
        raise ValueError(f"source_radius must be a whole number of pixels, got {source_radius!r}")
    radius = int(source_radius)
    if not 0 <= radius <= MAX_SOURCE_RADIUS:
        raise ValueError(f"source_radius must be in [0, {MAX_SOURCE_RADIUS}], got {radius}")
    return radius


def _check_max_time(max_time: float | None) -> float:
    if max_time is None:
        return math.inf
    limit = float(max_time)
    if math.isnan(limit) or limit < 0:
        raise ValueError(f"max_time must be >= 0 (or None for no limit), got {max_time!r}")
    return limit
