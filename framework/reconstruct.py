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
   smoothing spline is fitted through the matches in the disparity space ``(u, v, d)``, against
   the arc length there: in that space the matching noise is about the same in every
   coordinate, in pixels (in millimetres it is several times larger in depth than across). Its
   strength is a length, ``smoothing_px`` = h: the spline acts as the low-pass filter
   ``S = 1 / (1 + (h omega)^4)`` along the arc, applied twice (Tukey's twicing,
   ``1 - (1 - S)^2``), so noise wiggles go while true bends (radius r) shrink by only about
   ``(h / r)^8``. By default (``"auto"``) h is the lightest one of a ladder at which the length
   has settled (see `auto_smoothing_px`): tied to the noise actually present, none for exact
   centrelines. Generalised cross-validation was tried and rejected: it takes slowly wandering
   (correlated) noise of a traced centreline for signal, and the length grows by several per
   cent. ``noise_px`` instead sets the residual RMS the spline may leave (the discrepancy
   principle), for a known noise level.
4. **Length.** The polyline length of the curve resampled densely (``resample_px``), in 3D.

`reconstruct` is the entry point; `triangulate` and `polyline_length` are usable on their own.
"""
from __future__ import annotations

import warnings
from typing import Literal

import numpy as np
from pydantic import Field, field_validator
from scipy.interpolate import make_interp_spline
from scipy.ndimage import gaussian_filter1d

from .errors import ReconstructionError
from .plugin import Params
from .smoothing import SmoothingSplines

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
    smoothing_px: float | Literal["auto"] = Field(
        "auto",
        description="smoothing length h (pixels of arc in disparity space; 0.5 to 100): wiggles shorter than about 2*pi*h are removed, a bend of radius r shrinks by about (h/r)^8; 'auto': the lightest h at which the length has settled",
    )
    noise_px: float | None = Field(
        None, gt=0, le=10,
        description="if set, the smoothing is chosen instead so that the spline leaves this residual RMS (pixels, per coordinate of u, v, disparity): the expected noise of the matches",
    )

    @field_validator("smoothing_px")
    @classmethod
    def _smoothing_range(cls, value):
        if value != "auto" and not 0.5 <= value <= 100:
            raise ValueError(f"smoothing_px must be 'auto' or between 0.5 and 100 (got {value})")
        return value

    polyline: bool = Field(
        False, description="measure the straight segments between the triangulated points, as the paper does (no spline, no smoothing)"
    )
    resample_px: float = Field(
        0.5, gt=0, le=10, description="spacing (pixels of the disparity space) at which the curve is resampled to measure its length"
    )
    max_stretch: float = Field(
        4.0, ge=0,
        description="the 3D thread may be at most this many times as long as its course at one depth (each point moved along its ray to the median depth; 1 for a thread parallel to the image, 4 for one inclined 76 degrees from it all along): beyond it the depth swings along the thread, the two views' traces are not of one thread (a tip on clutter in one view), and the reconstruction fails (0: no check)",
    )


def stretch(points: np.ndarray) -> float:
    """How many times as long the (N, 3) camera-frame polyline is as its course at one depth: each
    point moved along its ray from the camera centre to the median depth (`ReconstructParams.max_stretch`)."""
    pts = np.asarray(points, dtype=np.float64)
    flat = pts * (np.median(pts[:, 2]) / pts[:, 2])[:, None]
    return polyline_length(pts) / max(polyline_length(flat), 1e-12)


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


def _theil_sen_at(s: np.ndarray, d: np.ndarray, at: np.ndarray) -> np.ndarray:
    """The Theil-Sen line through each row of neighbours (``s``, ``d``: (N, K)) at ``at`` (N,):
    the median of the pairwise slopes, then the median intercept."""
    width = s.shape[1]
    a, b = np.triu_indices(width, k=1)
    ds = s[:, b] - s[:, a]
    with np.errstate(divide="ignore", invalid="ignore"):
        slopes = (d[:, b] - d[:, a]) / ds
    finite = (ds > 0) & np.isfinite(slopes)
    if finite.all():  # the common case: np.median gives what np.nanmedian would, ten times faster
        slope = np.median(slopes, axis=1)
    else:
        with warnings.catch_warnings():  # a window without any slope (all at one arc position)
            warnings.simplefilter("ignore", RuntimeWarning)
            slope = np.nanmedian(np.where(finite, slopes, np.nan), axis=1)
    slope = np.where(np.isfinite(slope), slope, 0.0)
    intercept = np.median(d - slope[:, None] * s, axis=1)
    return intercept + slope * at


def robust_disparity_outliers(
    arc: np.ndarray, disparity: np.ndarray, window: int, max_jump: float, *, second_look: bool = False
) -> np.ndarray:
    """True where a disparity differs by more than ``max_jump`` from the Theil-Sen line through
    its ``2 * window`` nearest neighbours (by order along the thread; shifted at the ends).

    ``arc`` (N,) positions along the thread, increasing; ``disparity`` (N,). The medians ignore
    up to about half of the neighbours being wrong, so a short run of bad matches stands out
    against the good ones round it. A good point beside such a run has it among its neighbours,
    and where the run is half of them it drags the line off: with ``second_look`` each flagged
    point is tested again against the line through its ``2 * window`` nearest unflagged points,
    and kept if it fits that."""
    n = len(arc)
    width = min(2 * window, n - 1)
    if width < 2:
        return np.zeros(n, dtype=bool)
    idx = np.arange(n)
    start = np.clip(idx - window, 0, n - 1 - width)
    span = start[:, None] + np.arange(width + 1)[None, :]  # consecutive indices around i, i included
    neighbours = span[span != idx[:, None]].reshape(n, width)
    flagged = np.abs(disparity - _theil_sen_at(arc[neighbours], disparity[neighbours], arc)) > max_jump
    clean = np.flatnonzero(~flagged)
    if not second_look or not flagged.any() or len(clean) < width:
        return flagged
    looked = np.flatnonzero(flagged)
    place = np.searchsorted(clean, looked)  # where each flagged point sits among the clean ones
    first = np.clip(place - window, 0, len(clean) - width)
    around = clean[first[:, None] + np.arange(width)[None, :]]
    refit = _theil_sen_at(arc[around], disparity[around], arc[looked])
    flagged[looked[np.abs(disparity[looked] - refit) <= max_jump]] = False
    return flagged


def _chord_parameter(points: np.ndarray) -> np.ndarray:
    return np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(points, axis=0), axis=1))])


def curve_parameter(uvd: np.ndarray, sigma: float = 2.0) -> np.ndarray:
    """The spline parameter: arc length in disparity space of a lightly smoothed copy of the
    points (a Gaussian of ``sigma`` samples). Chord lengths of the noisy points themselves would
    hide part of the noise in the parameter, where the smoothing cannot see it. The ends are
    extended by point reflection before filtering, so that a straight run keeps its spacing up
    to the last point (a plain Gaussian would squeeze the parameter there and pull the fitted
    ends inward along the thread)."""
    n = len(uvd)
    pad = int(4 * sigma) + 1
    if n <= pad + 1:
        t = _chord_parameter(uvd)
    else:
        head = 2.0 * uvd[0] - uvd[pad:0:-1]
        tail = 2.0 * uvd[-1] - uvd[-2:-pad - 2:-1]
        padded = np.concatenate([head, uvd, tail])
        t = _chord_parameter(gaussian_filter1d(padded, sigma, axis=0, mode="nearest")[pad:pad + n])
    # Strictly increasing, whatever the smoothing did to nearly repeated points.
    return t + 1e-6 * np.arange(n)


def smoothing_spline(
    t: np.ndarray, values: np.ndarray, smoothing_px: float, *, twice: bool = True, splines: SmoothingSplines | None = None
):
    """A cubic smoothing spline through ``values`` (N, D) at ``t``, as a callable of t.

    The penalty is lambda * integral f''^2 with lambda = rho * h^4 (rho points per unit of t,
    h = ``smoothing_px``), which makes the spline the low-pass filter S = 1 / (1 + (h omega)^4)
    at any point density. With ``twice`` the residual is smoothed once more and added back
    (Tukey's twicing): the filter becomes 1 - (1 - S)^2, which keeps bends of radius r to within
    (h / r)^8 instead of (h / r)^4, at the price of letting twice as much high-frequency noise
    through (still 2 / (h omega)^4). ``splines``: the `SmoothingSplines` of ``t``, when several
    fits share it (the same splines, built once)."""
    density = (len(t) - 1) / max(float(t[-1] - t[0]), 1e-12)
    lam = density * smoothing_px**4
    splines = splines if splines is not None else SmoothingSplines(t)
    first = splines.fit(values, lam)
    if not twice:
        return first
    second = splines.fit(values - first(t), lam)
    return lambda x: first(x) + second(x)


def _spline_for_noise(t: np.ndarray, values: np.ndarray, noise_px: float):
    """The smoothing spline whose residual RMS (per coordinate) is ``noise_px``: the
    discrepancy principle, by bisection on log lambda (the residual grows with lambda)."""
    scale = max(float(t[-1] - t[0]), 1.0)
    lo, hi = 3 * np.log10(scale) - 14, 3 * np.log10(scale) + 6  # lambda scales as length^3
    splines = SmoothingSplines(t)

    def rms(log_lam: float) -> float:
        fit = splines.fit(values, 10.0**log_lam)
        return float(np.sqrt(np.mean((fit(t) - values) ** 2)))

    if rms(hi) <= noise_px:
        return splines.fit(values, 10.0**hi)
    for _ in range(30):
        mid = 0.5 * (lo + hi)
        if rms(mid) > noise_px:
            hi = mid
        else:
            lo = mid
    return splines.fit(values, 10.0**lo)


SMOOTHING_LADDER_PX = (2.0, 3.0, 4.0, 6.0, 8.0, 12.0, 16.0, 24.0)


SETTLED_CHANGE = 1e-3  # a step of the ladder that changes the length by about this much or less has settled
NOISY_CHANGE = 5e-3  # a first step that changes it by more: the light steps still remove noise
NOISY_MIN_PX = 12.0  # then, if nothing settles, the flattest steps from this rung on
UNSETTLED_SPREAD = 0.5  # unsettled: a step whose change is (1 + this) times the least weighs 1/e as much
LADDER_MAX_POINTS = 250  # the smoothing search runs on at most about this many points


def auto_smoothing_px(t: np.ndarray, uvd: np.ndarray, dense_t: np.ndarray, rectification) -> float:
    """The lightest smoothing length at which the thread's length has settled.

    Along `SMOOTHING_LADDER_PX` the 3D length first falls quickly as the smoothing grows (noise
    wiggles go), then levels off, then falls again, slowly, as true bends start to shrink. The
    first length of the ladder whose next step changes it by less than `SETTLED_CHANGE` (0.1 %)
    is where the noise is gone and the bias not yet begun. Exact data settle at once (the
    lightest smoothing); noisy data, correlated noise too, further along. If no step settles,
    the flattest step: of the whole ladder when its first step changes the length by less than
    `NOISY_CHANGE` (a clean thread whose bends start to shrink at once), else, for points at
    most 4 px apart (a dense centreline), of the steps from `NOISY_MIN_PX` on: the lengths fall
    steeply at first there because of noise, wandering along the thread, that the light steps
    leave, and one of them flat by chance must not stop the climb (on a tuning scene +7.7 % at
    3 px against +1.3 % at 16 px). A few keypoints far apart start the ladder at half their
    spacing, where its first steps already cut the bends the sampling left: steep for a curly
    thread, noise or none.

    Both choices are soft (`ladder_weights`): a step settles with weight exp(-change /
    `SETTLED_CHANGE`), the first to settle taking what the lighter ones left, and what no step
    took goes to the flattest steps. The smoothing length is the weighted geometric mean of the
    rungs. A hard threshold made the length jump with the data: two centrelines a few tenths of
    a pixel apart (the same scene traced with and without a sub-pixel change) settled at 3 and
    at 16 px, 99.8 and 97.4 mm for a 100 mm thread (tuning scene 8181 0134-dark), as a chance
    flat step fell just under the bar or just over it. Soft, the mean length error within 5 % on
    the 546 tuning scenes (truth tip) fell from 0.3585 to 0.3518 %, on the 168 validation scenes
    from 0.3957 to 0.3905 %.
    """
    # The smoothing length is in pixels of arc, whatever the point density (lambda scales with
    # it), so the search may run on every k-th point: the spline fit is linear but slow per point.
    step = max(1, len(t) // LADDER_MAX_POINTS)
    if step > 1:
        keep = np.r_[np.arange(0, len(t) - 1, step), len(t) - 1]
        t, uvd = t[keep], uvd[keep]
    # Below about half the spacing of the points every h interpolates them: the ladder starts there.
    scale = max(1.0, 0.5 * float(np.median(np.diff(t))) / SMOOTHING_LADDER_PX[0])
    ladder = [h * scale for h in SMOOTHING_LADDER_PX]

    splines = SmoothingSplines(t)  # every rung fits at the same t
    lengths = np.array([
        polyline_length(triangulate(smoothing_spline(t, uvd, h, splines=splines)(dense_t), rectification)) for h in ladder
    ])
    changes = np.abs(np.diff(lengths)) / np.maximum(lengths[1:], 1e-12)
    weights = ladder_weights(changes, dense=scale == 1.0)
    return float(np.exp(weights @ np.log(ladder)))


def ladder_weights(changes: np.ndarray | list[float], *, dense: bool) -> np.ndarray:
    """How much each rung of the smoothing ladder counts (`auto_smoothing_px`), ``changes[i]``
    being the relative change of the length from rung i to rung i + 1 (one rung more than
    changes; the last rung only ever as a step's upper end). Step i settles with weight
    s_i = exp(-changes[i] / `SETTLED_CHANGE`) and rung i takes s_i times what the lighter steps
    left; the rest (the ladder's chance of never settling) goes to the flattest steps, each
    weighing exp(-(changes[i] / least - 1) / `UNSETTLED_SPREAD`): of the whole ladder, or for a
    ``dense`` centreline whose first step changes the length by more than `NOISY_CHANGE` only of
    the steps from `NOISY_MIN_PX` on (noise is still being removed below). Sums to 1."""
    c = np.asarray(changes, dtype=np.float64)
    c = np.where(np.isfinite(c), c, np.inf)  # a rung whose curve could not be measured never settles
    weights = np.zeros(len(c) + 1)
    left = 1.0
    for i, settled in enumerate(np.exp(-c / SETTLED_CHANGE)):
        weights[i] = left * settled
        left *= 1.0 - settled
    first = 0
    if dense and c[0] > NOISY_CHANGE:
        first = min(int(np.searchsorted(np.asarray(SMOOTHING_LADDER_PX), NOISY_MIN_PX)), len(c) - 1)
    rest = c[first:]
    least = float(rest.min())
    flat = np.exp(-(rest / max(least, 1e-12) - 1.0) / UNSETTLED_SPREAD) if np.isfinite(least) else np.ones(len(rest))
    weights[first:first + len(rest)] += left * flat / flat.sum()
    return weights


def _curve(uvd: np.ndarray, params: ReconstructParams, rectification):
    """The fitted curve through the matches in disparity space: (fit at the matches, dense)."""
    t = curve_parameter(uvd)
    n = len(uvd)
    dense_t = np.linspace(0.0, t[-1], max(int(np.ceil(t[-1] / params.resample_px)) + 1, n))
    if params.polyline:
        return uvd, np.column_stack([np.interp(dense_t, t, uvd[:, k]) for k in range(3)])
    if params.smoothing and n >= 5:
        if params.noise_px is not None:
            spline = _spline_for_noise(t, uvd, params.noise_px)
        else:
            h = params.smoothing_px
            if h == "auto":
                h = auto_smoothing_px(t, uvd, dense_t, rectification)
            spline = smoothing_spline(t, uvd, float(h))
        return spline(t), spline(dense_t)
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
        jumps = robust_disparity_outliers(arc, uvd[:, 2], params.outlier_window, params.max_disparity_jump_px)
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

    fitted, dense = _curve(uvd, params, rectification)
    points = rectification.rectified_to_left_camera(triangulate(fitted, rectification))
    dense_mm = triangulate(dense, rectification)  # a rotation keeps lengths: stay rectified
    if not (np.all(np.isfinite(points)) and np.all(np.isfinite(dense_mm)) and np.all(dense_mm[:, 2] > 0)):
        raise ReconstructionError("the fitted thread passes behind the cameras (degenerate disparities)", stage=STAGE)
    if params.max_stretch > 0 and (found := stretch(dense_mm)) > params.max_stretch:
        raise ReconstructionError(
            f"the 3D thread would be {found:.1f} times as long as its course at one depth (reconstruct.max_stretch "
            f"{params.max_stretch:g}): its depth swings along it, so the two views' traces are not of one thread", stage=STAGE,
        )
    return points, polyline_length(dense_mm)
