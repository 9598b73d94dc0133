"""Triangulation, outlier removal, smoothing and length of the thread (Section IV-C, eq. 23).

From matched rectified points (a matcher's output) to the thread's 3D centreline in the ORIGINAL
left camera frame and its length:

1. **Triangulation.** Eq. 23, ``Z = F b / (u_l - u_r)``, ``X = u_l Z / F``, ``Y = v_l Z / F``,
   generalised to the rectified geometry with the disparity-to-depth matrix ``Q`` of
   ``cv2.stereoRectify`` (principal points, and the rare case of differing ones), then rotated
   from the rectified left frame back to the left camera's (``R1^T``).
2. **Outliers.** Pairs whose rows differ (not on one epipolar line), whose depth is not positive,
   or whose disparity jumps away from what its neighbours along the thread predict.
3. **Smoothing.** Noise inflates a polyline's length (zig-zags add length), so by default a
   smoothing spline is fitted through the matches, one per coordinate of the disparity space
   ``(u, v, d)`` against the arc length there: in that space the matching noise is about the same
   in every coordinate, in pixels, while in millimetres it is several times larger in depth than
   across. Its strength is ``noise_px`` (the residual RMS the spline may leave) or, left unset,
   chosen from the data by generalised cross-validation.
4. **Length.** The polyline length of the curve resampled densely (``resample_px``), in 3D.

`reconstruct` is the entry point; `triangulate` and `polyline_length` are usable on their own.
"""
from __future__ import annotations

import warnings

import numpy as np
from pydantic import Field
from scipy.interpolate import make_interp_spline, make_smoothing_spline

from .errors import ReconstructionError
from .plugin import Params

STAGE = "reconstruct"


class ReconstructParams(Params):
    """How matched points become a 3D thread and a length."""

    min_matches: int = Field(5, ge=2, description="fewest point pairs that must survive the outlier tests")
    max_row_difference_px: float = Field(
        2.0, gt=0, description="a pair whose rectified rows differ by more than this is not on one epipolar line: dropped"
    )
    max_disparity_jump_px: float = Field(
        5.0, gt=0, description="a pair whose disparity differs by more than this from the line its neighbours along the thread predict is dropped"
    )
    outlier_window: int = Field(3, ge=1, le=20, description="neighbours on each side that predict a pair's disparity")
    smoothing: bool = Field(
        True, description="fit a smoothing spline through the triangulated points (off: a cubic spline through them exactly)"
    )
    noise_px: float | None = Field(
        None, gt=0, le=10,
        description="smoothing strength: the expected noise of the matched points (pixels, per coordinate of u, v, disparity); unset: chosen from the data by generalised cross-validation",
    )
    polyline: bool = Field(
        False, description="measure the straight segments between the triangulated points, as the paper does (no spline, no smoothing)"
    )
    resample_px: float = Field(
        0.5, gt=0, le=10, description="spacing (pixels of the disparity space) at which the curve is resampled to measure its length"
    )


def polyline_length(points: np.ndarray) -> float:
    """Sum of the segment lengths of an (N, D) polyline."""
    pts = np.asarray(points, dtype=np.float64)
    if len(pts) < 2:
        return 0.0
    return float(np.linalg.norm(np.diff(pts, axis=0), axis=1).sum())


def triangulate(uvd: np.ndarray, rectification) -> np.ndarray:
    """(N, 3) rows of (u_left, v, disparity) in rectified pixels -> (N, 3) points, rectified left
    frame, millimetres (eq. 23 through ``Q``). Non-positive depths come out as they are."""
    uvd = np.asarray(uvd, dtype=np.float64).reshape(-1, 3)
    homogeneous = np.column_stack([uvd, np.ones(len(uvd))]) @ rectification.Q.T
    with np.errstate(divide="ignore", invalid="ignore"):
        return homogeneous[:, :3] / homogeneous[:, 3:4]


def _robust_disparity_outliers(arc: np.ndarray, disparity: np.ndarray, window: int, max_jump: float) -> np.ndarray:
    """True where a disparity differs by more than ``max_jump`` from the Theil-Sen line through
    its ``2 * window`` nearest neighbours (by order along the thread; shifted at the ends)."""
    n = len(arc)
    width = min(2 * window, n - 1)
    if width < 2:
        return np.zeros(n, dtype=bool)
    idx = np.arange(n)
    start = np.clip(idx - window, 0, n - 1 - width)
    span = start[:, None] + np.arange(width + 1)[None, :]  # consecutive indices around i, i included
    neighbours = span[span != idx[:, None]].reshape(n, width)
    s, d = arc[neighbours], disparity[neighbours]
    a, b = np.triu_indices(width, k=1)
    ds = s[:, b] - s[:, a]
    with np.errstate(divide="ignore", invalid="ignore"):
        slopes = (d[:, b] - d[:, a]) / ds
    slopes = np.where(ds > 0, slopes, np.nan)
    with warnings.catch_warnings():  # a window without any slope (all at one arc position)
        warnings.simplefilter("ignore", RuntimeWarning)
        slope = np.nanmedian(np.where(np.isfinite(slopes), slopes, np.nan), axis=1)
    slope = np.where(np.isfinite(slope), slope, 0.0)
    intercept = np.median(d - slope[:, None] * s, axis=1)
    predicted = intercept + slope * arc
    return np.abs(disparity - predicted) > max_jump


def _chord_parameter(points: np.ndarray) -> np.ndarray:
    return np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(points, axis=0), axis=1))])


def _fit_coordinate(t: np.ndarray, y: np.ndarray, noise_px: float | None):
    """A cubic smoothing spline y(t); GCV when ``noise_px`` is None, else the smoothing whose
    residual RMS equals ``noise_px`` (bisection on log lambda; residual grows with lambda)."""
    if noise_px is None:
        return make_smoothing_spline(t, y)
    scale = max(float(t[-1] - t[0]), 1.0)
    lo, hi = -8.0 + 3 * np.log10(scale) - 6, 3 * np.log10(scale) + 6  # lambda ~ length^3
    rms = lambda lam: float(np.sqrt(np.mean((make_smoothing_spline(t, y, lam=lam)(t) - y) ** 2)))  # noqa: E731
    if rms(10.0**hi) <= noise_px:
        return make_smoothing_spline(t, y, lam=10.0**hi)
    for _ in range(40):
        mid = 0.5 * (lo + hi)
        if rms(10.0**mid) > noise_px:
            hi = mid
        else:
            lo = mid
    return make_smoothing_spline(t, y, lam=10.0**lo)


def _curve(uvd: np.ndarray, params: ReconstructParams):
    """The fitted curve through the matches in disparity space: (fit at the matches, dense)."""
    t = _chord_parameter(uvd)
    n = len(uvd)
    dense_t = np.linspace(0.0, t[-1], max(int(np.ceil(t[-1] / params.resample_px)) + 1, n))
    if params.polyline:
        return uvd, np.column_stack([np.interp(dense_t, t, uvd[:, k]) for k in range(3)])
    if params.smoothing and n >= 5:
        splines = [_fit_coordinate(t, uvd[:, k], params.noise_px) for k in range(3)]
        fitted = np.column_stack([sp(t) for sp in splines])
        dense = np.column_stack([sp(dense_t) for sp in splines])
        return fitted, dense
    spline = make_interp_spline(t, uvd, k=min(3, n - 1))
    return uvd, spline(dense_t)


def reconstruct(
    left_points: np.ndarray, right_points: np.ndarray, rectification, params: ReconstructParams | None = None
) -> tuple[np.ndarray, float]:
    """Matched rectified points (K, 2) each, tip to end -> (points_mm (N, 3), length_mm).

    ``points_mm`` are the thread's centreline points in the ORIGINAL left camera frame (that of
    K1), tip first, one per surviving match (on the fitted curve when smoothing). ``length_mm`` is
    the length of the curve through them. Raises `ReconstructionError` (stage ``reconstruct``)
    when the geometry is degenerate or too few pairs survive.
    """
    params = params or ReconstructParams()
    left = np.asarray(left_points, dtype=np.float64).reshape(-1, 2)
    right = np.asarray(right_points, dtype=np.float64).reshape(-1, 2)
    if left.shape != right.shape:
        raise ReconstructionError(
            f"{len(left)} left points but {len(right)} right points: matches must come in pairs", stage=STAGE
        )
    finite = np.all(np.isfinite(left), axis=1) & np.all(np.isfinite(right), axis=1)
    left, right = left[finite], right[finite]
    if len(left) < params.min_matches:
        raise ReconstructionError(f"only {len(left)} point pairs to triangulate (need {params.min_matches})", stage=STAGE)

    # Rows must agree (the epipolar constraint); depth must be positive.
    on_row = np.abs(left[:, 1] - right[:, 1]) <= params.max_row_difference_px
    uvd = np.column_stack([left[:, 0], 0.5 * (left[:, 1] + right[:, 1]), left[:, 0] - right[:, 0]])
    depth = triangulate(uvd, rectification)[:, 2]
    in_front = np.isfinite(depth) & (depth > 0)
    if not np.any(in_front):
        raise ReconstructionError(
            "no point pair has a positive disparity (every match lies at or behind the cameras); "
            "are the left and right images swapped?", stage=STAGE,
        )
    keep = on_row & in_front
    left, uvd = left[keep], uvd[keep]
    if len(uvd) >= 3:
        arc = _chord_parameter(left)
        jumps = _robust_disparity_outliers(arc, uvd[:, 2], params.outlier_window, params.max_disparity_jump_px)
        left, uvd = left[~jumps], uvd[~jumps]
    # A zero-length step leaves the spline parameter constant: keep the first of repeated pairs.
    if len(uvd) >= 2:
        step = np.linalg.norm(np.diff(uvd, axis=0), axis=1)
        uvd = uvd[np.concatenate([[True], step > 1e-9])]
    if len(uvd) < params.min_matches:
        raise ReconstructionError(
            f"only {len(uvd)} of {len(finite)} point pairs survive the outlier tests (need {params.min_matches})",
            stage=STAGE,
        )

    fitted, dense = _curve(uvd, params)
    points = rectification.rectified_to_left_camera(triangulate(fitted, rectification))
    dense_mm = triangulate(dense, rectification)  # a rotation keeps lengths: stay rectified
    if not (np.all(np.isfinite(points)) and np.all(np.isfinite(dense_mm)) and np.all(dense_mm[:, 2] > 0)):
        raise ReconstructionError("the fitted thread passes behind the cameras (degenerate disparities)", stage=STAGE)
    return points, polyline_length(dense_mm)
