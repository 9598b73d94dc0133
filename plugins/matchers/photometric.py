"""Photometric disparity refinement: the disparity along the thread from the images themselves.

Row matching (Fig. 7) pairs two centrelines traced independently, so each view's sub-pixel
tracing error enters the disparity: a few tenths of a pixel that wander slowly along the thread
(the response's ridge is pulled by the shading and the shadow beside the thread, differently in
each view), and depth magnifies them (Z = f·b/d, eq. 23). The thread looks almost the same in
both rectified views, so the disparity can instead be measured by comparing the images: a patch
that follows the thread round each left point is compared with the right image shifted along the
row, and the shift with the least difference is the disparity there.

The patch is an oriented strip, ``along_px`` either way along the thread's tangent and
``across_px`` either way across it (the thread and a margin of background). Each channel is
compared after removing the patch's mean (a brightness offset between the views costs
nothing): the zero-mean sum of squared differences, over shifts of ``step_px`` within
``search_px`` of the given disparity, and a parabola through the best shift and its neighbours
gives the sub-pixel minimum. Where the thread runs along the rows (|dy/ds| below ``min_slope``)
a row shift slides the patch along the thread and changes little (the aperture problem); there,
and where the minimum lies at the edge of the search or is not a strict minimum, the correction
is interpolated along the thread from its neighbours.

`refine_along_rows` then measures across the stretches along the rows that this left out: a
patch that follows the thread for 10 px either way, bent with it, sees the thread's gentle bends
and the grain along it, which a row shift does not slide along the thread; only where the
difference between the best and the worst shift is large (``min_contrast``) does a shift count.

Both start from the row crossings' disparity and search near it. Where the right trace itself
wandered off the thread for a stretch, the crossings there are 10-40 px off, beyond any local
search; `disparity_path` then finds the disparity along the left centreline alone, as one path
through the strips' differences at every disparity of the thread's range (dynamic programming
with a cost per pixel of disparity change), and `adopt_path` takes it over whole stretches where
it parts from the given disparity and matches clearly better. `repair_disparity` does both only
round the samples whose strip no longer matches at the given disparity (`strip_costs`).

Where the thread's last stretch runs along the rows, its far end is the one thing there that a
row shift does not slide along the thread: `measure_end` finds the end's disparity with a patch
round it, where the line stops (the matcher had paired the two views' traced ends, whose errors
along the thread become disparity).

`refine_disparity`, `refine_along_rows`, `repair_disparity` and `measure_end` are the pure
functions; the interpolated matcher uses them with ``photometric``, ``photometric_rows``,
``photometric_path`` and ``photometric_end``.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from suturekit.framework.imageops import sample_cubic, to_float

from . import _photometric
from .polyline import arc_length


def _tangents(points: np.ndarray, chord: int = 3) -> np.ndarray:
    """Unit tangents from chords ``chord`` samples either way (steadier than neighbours)."""
    n = len(points)
    ahead = points[np.minimum(np.arange(n) + chord, n - 1)]
    behind = points[np.maximum(np.arange(n) - chord, 0)]
    tangent = ahead - behind
    norm = np.hypot(tangent[:, 0], tangent[:, 1])
    norm[norm == 0] = 1.0
    return tangent / norm[:, None]


def sample_index(arc: np.ndarray, spacing_px: float) -> np.ndarray:
    """The indices of the points about ``spacing_px`` apart along a polyline of arc lengths
    ``arc`` (increasing), its last point included: where the strips are compared."""
    return np.unique(np.concatenate([np.searchsorted(arc, np.arange(0.0, arc[-1], spacing_px)), [len(arc) - 1]]))


def _strips(centres: np.ndarray, tangent: np.ndarray, along_px: float, across_px: float, across_step_px: float = 1.0) -> np.ndarray:
    """The sample points of the strip round each of ``centres`` (N, 2; ``tangent`` (N, 2) unit,
    along the thread): 1 px apart along it within ``along_px`` either way, ``across_step_px``
    apart across it within ``across_px``; (N, P, 2) float32."""
    normal = np.column_stack([-tangent[:, 1], tangent[:, 0]])
    along = np.arange(-along_px, along_px + 1e-9, 1.0)
    across = np.arange(-across_px, across_px + 1e-9, across_step_px)
    a, b = (g.ravel() for g in np.meshgrid(along, across, indexing="ij"))
    return (centres[:, None, :] + a[None, :, None] * tangent[:, None, :] + b[None, :, None] * normal[:, None, :]).astype(np.float32)


def shifted_costs(
    right: np.ndarray, points: np.ndarray, shifts: np.ndarray, reference: np.ndarray, offsets: np.ndarray | None = None,
    *, native: bool = True,
) -> np.ndarray:
    """The zero-mean squared difference of each strip with the right image shifted along the row.

    ``right`` (HxW[xC] float32: the right image or a crop of it), ``points`` (N, P, 2: each
    strip's sample points, in ``right``'s pixels), ``shifts`` (N, K: each strip's disparities to
    try), ``reference`` (N, P[, C]: the strip's left samples, each channel's mean over the strip
    taken out), ``offsets`` (N, P, optional: a disparity per sample, added to every shift). The
    right image is sampled at (x - offset - shift, y) by cubic convolution (a = -0.75, edges
    replicated) and each channel's mean over the strip taken out of those samples v: returns
    sum (v - mean v - reference)^2 over the samples and channels, (N, K).

    ``native``: the compiled loop (`_photometric.shifted_ssd`: the kernel's exact weights, double
    sums, no (N, K, P, C) array; as many threads as OpenCV is allowed, `cv2.getNumThreads`;
    float64); else the numpy reference (`sample_cubic`, whose cv2.remap rounds the positions to
    1/32 px; float32), which agrees to about 1e-4 of the costs' size."""
    points = np.ascontiguousarray(points, dtype=np.float32)
    n, size = points.shape[:2]
    shifts = np.asarray(shifts, dtype=np.float64).reshape(n, -1)
    reference = np.asarray(reference, dtype=np.float32).reshape(n, size, -1)
    if native:
        return _photometric.shifted_ssd(np.ascontiguousarray(right, dtype=np.float32), points,
                                        None if offsets is None else np.asarray(offsets, dtype=np.float64).reshape(n, size),
                                        shifts, reference, max(1, cv2.getNumThreads()))
    total = shifts[:, :, None] if offsets is None else np.asarray(offsets, dtype=np.float64).reshape(n, 1, size) + shifts[:, :, None]
    moved = np.repeat(points[:, None], shifts.shape[1], axis=1)
    moved[..., 0] -= total.astype(np.float32)
    candidate = sample_cubic(right, moved).reshape(n, shifts.shape[1], size, -1)  # (N, K, P, C)
    candidate -= _mean_over_patch(candidate)
    candidate -= reference[:, None]
    candidate *= candidate
    return candidate.reshape(n, shifts.shape[1], -1).sum(axis=2)


def _parabola(cost: np.ndarray, at: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The parabola through each row's costs at ``at`` and its two neighbours (``at`` kept off
    the ends): (the middle index, the minimum's offset from it in steps, within half a step, and
    the curvature)."""
    rows = np.arange(len(cost))
    i = np.clip(at, 1, cost.shape[1] - 2)
    c0, c1, c2 = cost[rows, i - 1], cost[rows, i], cost[rows, i + 1]
    curvature = c0 - 2 * c1 + c2
    offset = np.clip(0.5 * (c0 - c2) / np.where(curvature > 0, curvature, 1.0), -0.5, 0.5)
    return i, offset, curvature


def _mean_over_patch(values: np.ndarray) -> np.ndarray:
    """``values.mean(axis=2, keepdims=True)`` of (N, K, P[, C]) float32 samples, bit for bit: the
    sum in the order numpy takes it for this layout (p = 0, 1, ... in turn, the reduced axis not
    the innermost), divided as numpy's mean divides (by the count as an intp). As P additions of
    whole (N, K[, C]) slices it runs several times quicker than numpy's reduction, whose inner loop
    is the C = 3 channels. (Grey samples, or one channel, are reduced along their innermost axis,
    pairwise: numpy's own mean then.)"""
    if values.ndim != 4 or values.shape[3] < 2:
        return values.mean(axis=2, keepdims=True)
    total = values[:, :, 0].copy()
    for p in range(1, values.shape[2]):
        total += values[:, :, p]
    np.true_divide(total, np.intp(values.shape[2]), out=total, casting="unsafe")
    return total[:, :, None]


def _crops(left_image: np.ndarray, right_image: np.ndarray, patch: np.ndarray, x_low: float, x_high: float):
    """The two images' region that the samples reach (``patch`` (..., 2): the left samples;
    ``x_low``, ``x_high``: the least and the greatest x any left or shifted right sample takes),
    with a margin for the cubic kernel's reach, so the crops' edges change nothing: only that is
    converted and sampled. Returns (left crop, right crop, the patch in the crops' pixels, float32)."""
    x0 = int(max(np.floor(x_low) - 3, 0))
    y0 = int(max(np.floor(patch[..., 1].min()) - 3, 0))
    x1 = int(np.ceil(x_high) + 4)
    y1 = int(np.ceil(patch[..., 1].max()) + 4)
    local = np.array(patch, dtype=np.float32)
    local[..., 0] -= np.float32(x0)
    local[..., 1] -= np.float32(y0)
    return to_float(left_image[y0:y1, x0:x1]), to_float(right_image[y0:y1, x0:x1]), local


def refine_disparity(
    left_image: np.ndarray,
    right_image: np.ndarray,
    left_points: np.ndarray,
    disparity: np.ndarray,
    *,
    along_px: float = 6.0,
    across_px: float = 4.0,
    search_px: float = 3.0,
    step_px: float = 0.5,
    across_step_px: float = 1.0,
    spacing_px: float = 2.0,
    min_slope: float = 0.3,
    wide_search_px: float | None = None,
    wide_ratio: float = 0.4,
    native: bool = True,
) -> tuple[np.ndarray, np.ndarray]:
    """The disparity at each left point (rectified (x, y), ordered along the thread) measured by
    comparing the two rectified images, starting from ``disparity`` (the row matches').

    The images are compared at points ``spacing_px`` apart along the thread. With
    ``wide_search_px`` (> ``search_px``) the search also reaches that far (in steps of twice
    ``step_px``, then ``step_px`` round the best), and a minimum there, inside the wide search,
    replaces the narrow search's where its difference is at most ``wide_ratio`` times the narrow
    one's least: the given disparity was farther off (one view's trace swung off the thread
    there, and the narrow search settled in a shallow dip). On plain stretches a wide search
    finds wrong minima too, but hardly deeper than the right one (0.6-0.9 of it on the tuning
    scenes looked at, against 0.05-0.4 where the given disparity was 5-9 px off).

    Returns (disparity, measured): ``measured`` is True where the images gave the disparity;
    elsewhere the correction (new minus given) is interpolated along the thread from the
    measured points (the given disparity is returned unchanged when fewer than two are).
    ``native``: the differences by the compiled loop, else by numpy (`shifted_costs`).
    """
    all_points = np.asarray(left_points, dtype=np.float64).reshape(-1, 2)
    all_given = np.asarray(disparity, dtype=np.float64).reshape(-1)
    if len(all_points) != len(all_given):
        raise ValueError(f"{len(all_points)} points but {len(all_given)} disparities")
    measured_all = np.zeros(len(all_points), dtype=bool)
    if len(all_points) < 2:
        return all_given.copy(), measured_all
    arc = arc_length(all_points)
    # measured every ``spacing_px`` along the arc (the patches overlap; the correction between
    # them is interpolated)
    at = sample_index(arc, spacing_px)
    points, given, tangent = all_points[at], all_given[at], _tangents(all_points)[at]
    patch = _strips(points, tangent, along_px, across_px, across_step_px)
    narrow = np.arange(-search_px, search_px + step_px / 2, step_px)
    wide = wide_search_px is not None and wide_search_px > search_px
    reach = wide_search_px if wide else search_px
    # only the images' region round the thread is converted and sampled
    left_crop, right_crop, patch = _crops(
        left_image, right_image, patch, min(patch[..., 0].min(), (patch[..., 0] - given[:, None]).min() - reach),
        max(patch[..., 0].max(), (patch[..., 0] - given[:, None]).max() + reach),
    )
    reference = sample_cubic(left_crop, patch)  # (N, P[, C])
    reference -= reference.mean(axis=1, keepdims=True)

    def costs(rows: np.ndarray, shifts: np.ndarray) -> np.ndarray:
        """The difference of each of ``rows``' patches with the right image at each shift
        (``shifts`` (K,) for all, or (len(rows), K) each): (len(rows), K)."""
        shifts = np.broadcast_to(shifts, (len(rows), shifts.shape[-1]))
        return shifted_costs(right_crop, patch[rows], given[rows][:, None] + shifts, reference[rows], native=native)

    everyone = np.arange(len(points))
    cost = costs(everyone, narrow)
    _, i, offset, strict = _least_cost(cost)
    shift = narrow[i] + offset * step_px
    if wide:
        # beyond the narrow search in steps of twice as long; where that finds a difference
        # at most wide_ratio of the narrow least, inside the wide search, the fine steps
        # round it give the minimum
        coarse_step = 2 * step_px
        outer = np.arange(search_px + coarse_step, wide_search_px + 1e-9, coarse_step)
        coarse = np.concatenate([-outer[::-1], outer])
        far = costs(everyone, coarse)
        k = np.argmin(far, axis=1)
        least = cost.min(axis=1)
        inside = (k > 0) & (k < len(coarse) - 1)
        looked = np.flatnonzero(inside & (far[everyone, k] <= wide_ratio * least))
        if len(looked):
            fine = coarse[k[looked]][:, None] + step_px * np.arange(-2, 3)[None, :]
            near = costs(looked, fine)
            _, j, fine_offset, fine_strict = _least_cost(near)
            deeper = fine_strict & (near[np.arange(len(looked)), j] <= wide_ratio * least[looked])
            take = looked[deeper]
            shift[take] = fine[deeper, j[deeper]] + fine_offset[deeper] * step_px
            strict[take] = True
    measured_disparity = given + shift
    measured = strict & (np.abs(tangent[:, 1]) >= min_slope)
    measured_all[at[measured]] = True
    if measured.sum() < 2:
        return all_given.copy(), measured_all
    correction = np.interp(arc, arc[at][measured], (measured_disparity - given)[measured])
    return all_given + correction, measured_all


def _least_cost(cost: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """For each row of ``cost`` (N, K: a cost per shift): the index of its least cost, the index
    of the middle of the three samples a parabola goes through (kept off the ends), the
    parabola's minimum as an offset from it in steps (within half a step), and whether the least
    cost is a strict minimum inside the search."""
    best = np.argmin(cost, axis=1)
    i, offset, curvature = _parabola(cost, best)
    return best, i, offset, (best > 0) & (best < cost.shape[1] - 1) & (curvature > 0)


def _stretches(arc: np.ndarray, measured: np.ndarray, min_gap_px: float, min_run_px: float = 0.0) -> list[tuple[int, int]]:
    """The unmeasured stretches between two measured points more than ``min_gap_px`` of arc
    apart, as the indices of their first and last points. A run of measured points shorter than
    ``min_run_px`` between two such stretches joins them (its points are looked at again)."""
    known = np.flatnonzero(measured)
    out: list[tuple[int, int]] = []
    for a, b in zip(known[:-1], known[1:]):
        if not (arc[b] - arc[a] > min_gap_px and b - a > 1):
            continue
        if out and min_run_px > 0 and arc[a] - arc[out[-1][1] + 1] < min_run_px:
            out[-1] = (out[-1][0], int(b) - 1)
        else:
            out.append((int(a) + 1, int(b) - 1))
    return out


def refine_along_rows(
    left_image: np.ndarray,
    right_image: np.ndarray,
    left_points: np.ndarray,
    disparity: np.ndarray,
    measured: np.ndarray,
    *,
    along_px: float = 10.0,
    across_px: float = 4.0,
    search_px: float = 6.0,
    step_px: float = 1.0,
    spacing_px: float = 2.0,
    smooth_px: float = 4.0,
    iterations: int = 3,
    min_gap_px: float = 6.0,
    min_contrast: float = 15.0,
    noise: float = 1.0 / 255.0,
    min_run_px: float = 6.0,
    native: bool = True,
) -> tuple[np.ndarray, np.ndarray]:
    """The disparity across the stretches along the rows that `refine_disparity` could not
    measure (between ``measured`` points), from the images, with patches long enough to see the
    thread bend.

    A short patch along a stretch that runs along the rows slides along the thread when shifted
    (the aperture problem), but the thread is never quite straight: a patch that follows the
    left centreline for ``along_px`` either way (bent with it) sees its gentle bends, and the
    right image shifted along the row matches it best where its bends line up. Such a long patch
    spans a changing disparity, so the disparity along it is taken from the current estimate and
    only a common shift is searched (within ``search_px``); the shifts found every
    ``spacing_px``, smoothed along the arc (a Gaussian of ``smooth_px``) and tied to 0 at the
    measured points on either side, are added, and the search is repeated ``iterations``
    times, each starting from the last (a long patch finds part of a bump's height at a time).
    A shift counts only where the patch has something to line up: the worst shift's difference
    at least ``min_contrast`` times the best one's (and the best one's taken as at least what
    ``noise`` per sample gives), and the minimum strict and inside the search. Returns
    (disparity, looked): ``looked`` marks the points in such stretches (more than ``min_gap_px``
    of arc between measured points); nothing else changes. ``native``: as `shifted_costs`."""
    points = np.asarray(left_points, dtype=np.float64).reshape(-1, 2)
    out = np.asarray(disparity, dtype=np.float64).reshape(-1).copy()
    measured = np.asarray(measured, dtype=bool).reshape(-1)
    looked = np.zeros(len(points), dtype=bool)
    if len(points) < 3 or measured.sum() < 2:
        return out, looked
    arc = arc_length(points)
    stretches = _stretches(arc, measured, min_gap_px, min_run_px)
    if not stretches:
        return out, looked
    for lo, hi in stretches:
        looked[lo:hi + 1] = True
    # the sample points: every ``spacing_px`` of arc between the measured points round each stretch
    centres = np.concatenate([np.arange(arc[lo - 1] + spacing_px, arc[hi + 1] - 1e-9, spacing_px) for lo, hi in stretches])
    ties = np.array([arc[lo - 1] for lo, _ in stretches] + [arc[hi + 1] for _, hi in stretches])  # correction 0 there
    if len(centres) == 0:
        return out, looked
    along = np.arange(-along_px, along_px + 1e-9, 1.0)
    across = np.arange(-across_px, across_px + 1e-9, 1.0)
    s = centres[:, None] + along[None, :]  # (N, A) arc positions of each patch's spine
    s = np.clip(s, arc[0], arc[-1])
    spine = np.stack([np.interp(s, arc, points[:, 0]), np.interp(s, arc, points[:, 1])], axis=-1)
    ahead = np.stack([np.interp(s + 2.0, arc, points[:, 0]), np.interp(s + 2.0, arc, points[:, 1])], axis=-1)
    behind = np.stack([np.interp(s - 2.0, arc, points[:, 0]), np.interp(s - 2.0, arc, points[:, 1])], axis=-1)
    tangent = ahead - behind
    tangent /= np.maximum(np.linalg.norm(tangent, axis=-1, keepdims=True), 1e-9)
    normal = np.stack([-tangent[..., 1], tangent[..., 0]], axis=-1)
    patch = (spine[:, :, None, :] + across[None, None, :, None] * normal[:, :, None, :]).reshape(len(centres), -1, 2)
    shifts = np.arange(-search_px, search_px + step_px / 2, step_px)
    # only the images' region round the stretches is converted and sampled: the left patches and
    # every shifted one in the right image (each search moves the disparity by at most
    # ``search_px``), with a margin for the cubic kernel's reach
    reach = out.max() + iterations * search_px, out.min() - iterations * search_px
    left_crop, right_crop, local = _crops(left_image, right_image, patch, patch[..., 0].min() - max(reach[0], 0.0),
                                          patch[..., 0].max() - min(reach[1], 0.0))
    reference = _references(left_crop, local)  # (N, P, C)
    # two patches that differ by noise of ``noise`` per sample differ by about this much: a
    # best match below it is no better than one at it (noiseless pictures of a straight thread
    # match "perfectly" anywhere along it)
    floor = 2.0 * reference[0].size * noise**2
    for _ in range(iterations):
        along_disparity = np.interp(s, arc, out)  # (N, A): the current estimate along each patch
        offsets = np.repeat(along_disparity[:, :, None], len(across), axis=2).reshape(len(centres), -1)
        cost = shifted_costs(right_crop, local, np.broadcast_to(shifts, (len(centres), len(shifts))), reference, offsets,
                             native=native)
        best, i, offset, strict = _least_cost(cost)
        found = shifts[i] + offset * step_px
        ok = _lines_up(cost, best, strict, min_contrast, floor)
        # the shifts along the arc, nothing at the measured points on either side of each stretch
        knots_s = np.concatenate([centres[ok], ties])
        knots_v = np.concatenate([found[ok], np.zeros(len(ties))])
        order = np.argsort(knots_s)
        correction = np.interp(arc, knots_s[order], knots_v[order])
        if smooth_px > 0:
            correction = _smooth_within(arc, correction, stretches, smooth_px)
        out[looked] += correction[looked]
    return out, looked


def measure_end(
    left_image: np.ndarray,
    right_image: np.ndarray,
    left_points: np.ndarray,
    disparity: np.ndarray,
    measured: np.ndarray,
    *,
    window_px: float = 20.0,
    max_slope: float = 0.2,
    along_px: float = 10.0,
    across_px: float = 4.0,
    search_px: float = 8.0,
    step_px: float = 0.25,
    min_contrast: float = 2.0,
    noise: float = 1.0 / 255.0,
    native: bool = True,
) -> tuple[np.ndarray, np.ndarray]:
    """The disparity at the thread's far end, from the images, where its last ``window_px`` of
    arc run along the rows (the chord's |dy/ds| below ``max_slope``).

    There no row crossing pairs the two views; the matcher pairs their traced ends instead, and
    each view's error along the thread becomes disparity (a 3D end millimetres too near or too
    far, a stretch of thread that is not there). But the end itself is where the line stops: a
    patch round the left end, ``along_px`` either way along the thread (the end of the line and
    the ground past it) and ``across_px`` across, matches the right image at one shift along the
    row only (searched within ``search_px`` of the given disparity in steps of ``step_px``), and
    wherever on the thread's last pixels the patch is centred the shift is the disparity there.
    A shift counts only where the patch has something to line up (as in `refine_along_rows`: the
    worst shift's difference at least ``min_contrast`` times the best one's, taken as at least
    what ``noise`` per sample gives) and the minimum is strict and inside the search. Returns
    (disparity, measured) with the last point's disparity replaced and marked measured where it
    was found; else both as given."""
    points = np.asarray(left_points, dtype=np.float64).reshape(-1, 2)
    out = np.asarray(disparity, dtype=np.float64).reshape(-1).copy()
    measured = np.asarray(measured, dtype=bool).reshape(-1).copy()
    if len(points) < 3 or len(out) != len(points):
        return out, measured
    arc = arc_length(points)
    start = int(np.searchsorted(arc, arc[-1] - window_px))
    chord = points[-1] - points[min(start, len(points) - 2)]
    length = float(np.hypot(*chord))
    if arc[-1] - arc[start] < 0.5 * window_px or length == 0 or abs(chord[1]) / (arc[-1] - arc[start]) >= max_slope:
        return out, measured
    patch = _strips(points[-1:], (chord / length)[None], along_px, across_px)  # (1, P, 2)
    shifts = np.arange(-search_px, search_px + step_px / 2, step_px)
    given = out[-1]
    left_crop, right_crop, local = _crops(left_image, right_image, patch, patch[..., 0].min() - max(given + search_px, 0.0),
                                          patch[..., 0].max() - min(given - search_px, 0.0))
    reference = _references(left_crop, local)
    cost = shifted_costs(right_crop, local, (given + shifts)[None], reference, native=native)
    best, i, offset, strict = _least_cost(cost)
    if _lines_up(cost, best, strict, min_contrast, 2.0 * reference[0].size * noise**2)[0]:
        out[-1] = given + shifts[i[0]] + offset[0] * step_px
        measured[-1] = True
    return out, measured


def _references(left_crop: np.ndarray, local: np.ndarray) -> np.ndarray:
    """The left image's patches at ``local`` (N, P, 2), each less its own mean: (N, P, C)."""
    reference = sample_cubic(left_crop, local).reshape(len(local), local.shape[1], -1)
    reference -= reference.mean(axis=1, keepdims=True)
    return reference


def _lines_up(cost: np.ndarray, best: np.ndarray, strict: np.ndarray, min_contrast: float, floor: float) -> np.ndarray:
    """Per row of ``cost`` (N, K), whether its least (at ``best``, ``strict``: `_least_cost`)
    marks a shift the patch lines up at: the worst shift's difference at least ``min_contrast``
    times the best one's, the best one's taken as at least ``floor`` (what noise alone gives)."""
    return strict & (cost.max(axis=1) >= min_contrast * np.maximum(cost[np.arange(len(cost)), best], floor))


def _smooth_within(arc: np.ndarray, values: np.ndarray, stretches, sigma_px: float) -> np.ndarray:
    """``values`` Gaussian-smoothed along the arc (``sigma_px``) within each stretch (see
    `_stretches`), the measured points on either side included (their value is 0)."""
    out = values.copy()
    for lo, hi in stretches:
        span = np.arange(lo - 1, hi + 2)
        d = arc[span][:, None] - arc[span][None, :]
        w = np.exp(-0.5 * (d / sigma_px) ** 2)
        out[lo:hi + 1] = ((w @ values[span]) / w.sum(axis=1))[1:-1]
    return out


@dataclass(frozen=True)
class DisparityPath:
    """`disparity_path`'s answer at its sample points (every ``spacing_px`` of the left arc):
    ``index`` the left points sampled, ``disparity`` the path's, ``cost`` the difference there
    (normalised: 0 alike, about 2 unrelated), and the cost volume ``costs`` (samples x
    ``shifts``) it was found in, so that other disparities can be weighed (`cost_at`); ``arc``
    the arc length at every left point and ``tangent`` the thread's direction at the samples,
    for `adopt_path`."""

    index: np.ndarray
    disparity: np.ndarray
    cost: np.ndarray
    shifts: np.ndarray
    costs: np.ndarray
    arc: np.ndarray
    tangent: np.ndarray

    def cost_at(self, disparity: np.ndarray) -> np.ndarray:
        """The normalised difference at each sample for the given disparities (linear between
        the volume's shifts; outside them the worst of the sample's)."""
        d = np.asarray(disparity, dtype=np.float64).reshape(-1)
        pos = (d - self.shifts[0]) / (self.shifts[1] - self.shifts[0])
        i = np.clip(np.floor(pos).astype(np.int64), 0, len(self.shifts) - 2)
        frac = np.clip(pos - i, 0.0, 1.0)
        rows = np.arange(len(d))
        out = (1 - frac) * self.costs[rows, i] + frac * self.costs[rows, i + 1]
        outside = (pos < 0) | (pos > len(self.shifts) - 1)
        out[outside] = self.costs[outside].max(axis=1)
        return out


def disparity_path(
    left_image: np.ndarray,
    right_image: np.ndarray,
    left_points: np.ndarray,
    disparity: np.ndarray,
    *,
    along_px: float = 6.0,
    across_px: float = 4.0,
    spacing_px: float = 2.0,
    margin_px: float = 24.0,
    step_px: float = 1.0,
    change_cost: float = 0.15,
    max_shifts: int = 241,
    chunk: int = 16,
) -> DisparityPath:
    """The disparity along the whole thread as one path through the images' differences, from
    the left centreline alone (the right one only bounds the search).

    Every ``spacing_px`` along the left arc the strip round the thread (as in
    `refine_disparity`) is compared with the right image at every disparity, ``step_px``
    apart, from ``margin_px`` below the given disparities' 5th percentile to as far above their
    95th: the zero-mean squared difference divided by the strip's own energy. Dynamic
    programming then picks the disparities that minimise the sum of those differences plus
    ``change_cost`` per pixel of disparity change between neighbours (a thread's depth changes
    gradually; along the rows, where a shift only slides the strip along the thread, the
    neighbours decide), and a parabola through each sample's neighbours gives it sub-pixel.
    Where one view's trace has wandered off the thread its row crossings (the given
    disparities) are far off, but the left strips still find the right image's thread."""
    points = np.asarray(left_points, dtype=np.float64).reshape(-1, 2)
    given = np.asarray(disparity, dtype=np.float64).reshape(-1)
    if len(points) != len(given) or len(points) < 2:
        raise ValueError(f"need at least 2 points with one disparity each, got {len(points)} and {len(given)}")
    arc = arc_length(points)
    index = sample_index(arc, spacing_px)
    centres, tangent = points[index], _tangents(points)[index]
    finite = given[np.isfinite(given)]
    lo = np.floor(np.percentile(finite, 5) - margin_px)
    hi = np.ceil(np.percentile(finite, 95) + margin_px)
    shifts = np.arange(lo, hi + step_px / 2, step_px)
    if len(shifts) > max_shifts:  # a range that wide is not one thread's
        middle = 0.5 * (lo + hi)
        shifts = middle + step_px * (np.arange(max_shifts) - max_shifts // 2)
    costs = strip_costs(left_image, right_image, centres, tangent, np.broadcast_to(shifts, (len(index), len(shifts))),
                        along_px=along_px, across_px=across_px, chunk=chunk)
    chosen = _cheapest_path(costs, change_cost * step_px)
    i, offset, curvature = _parabola(costs, chosen)
    offset = np.where((chosen == i) & (curvature > 0), offset, 0.0)  # none at the volume's edges
    return DisparityPath(index, shifts[chosen] + offset * step_px, costs[np.arange(len(index)), chosen], shifts, costs,
                         arc, tangent)


def strip_costs(
    left_image: np.ndarray, right_image: np.ndarray, centres: np.ndarray, tangent: np.ndarray, shifts: np.ndarray,
    *, along_px: float = 6.0, across_px: float = 4.0, chunk: int = 16, native: bool = True,
) -> np.ndarray:
    """The normalised difference between the strip round each left point of ``centres`` (N, 2;
    ``tangent`` its unit direction along the thread, ``along_px`` either way along it and
    ``across_px`` across) and the right image shifted left by each of that point's ``shifts``
    (N, K disparities): the zero-mean squared difference over the strip and the channels
    divided by the left strip's own energy, so 0 alike and about 1-2 unrelated (N, K).
    ``native``: as `shifted_costs` (the numpy reference takes ``chunk`` shifts at a time)."""
    centres = np.asarray(centres, dtype=np.float64).reshape(-1, 2)
    shifts = np.asarray(shifts, dtype=np.float64).reshape(len(centres), -1)
    patch = _strips(centres, tangent, along_px, across_px)
    left_crop, right_crop, patch = _crops(left_image, right_image, patch, patch[..., 0].min() - max(shifts.max(), 0.0),
                                          patch[..., 0].max() - min(shifts.min(), 0.0))
    reference = _references(left_crop, patch)  # (N, P, C)
    energy = np.einsum("npc,npc->n", reference, reference)
    scale = 1.0 / np.maximum(energy, 1e-6 * reference[0].size)
    if native:
        return shifted_costs(right_crop, patch, shifts, reference) * scale[:, None]
    costs = np.empty(shifts.shape)
    for k0 in range(0, shifts.shape[1], chunk):  # a few shifts at a time: the samples of all would be large
        costs[:, k0:k0 + chunk] = shifted_costs(right_crop, patch, shifts[:, k0:k0 + chunk], reference, native=False) * scale[:, None]
    return costs


def _cheapest_path(costs: np.ndarray, change: float) -> np.ndarray:
    """The column per row of ``costs`` (N, K) minimising the sum of the costs plus ``change``
    times the absolute difference of consecutive columns (Viterbi). The best predecessor of each
    column under the L1 transition, min over j of total[j] + change |i - j|, is the lesser of a
    running minimum of total[j] - change j from the left (plus change i) and of total[j] +
    change j from the right (less change i): O(K) per row."""
    n, k = costs.shape
    columns = np.arange(k)
    ramp = change * columns
    total = costs[0].astype(np.float64).copy()
    back = np.empty((n, k), dtype=np.int64)
    back[0] = columns
    for r in range(1, n):
        low = total - ramp
        low_min = np.minimum.accumulate(low)
        low_at = np.maximum.accumulate(np.where(low <= low_min, columns, 0))
        high = (total + ramp)[::-1]
        high_min = np.minimum.accumulate(high)[::-1]
        high_at = (k - 1 - np.maximum.accumulate(np.where(high <= np.minimum.accumulate(high), columns, 0)))[::-1]
        from_left = low_min + ramp
        from_right = high_min - ramp
        left_wins = from_left <= from_right
        back[r] = np.where(left_wins, low_at, high_at)
        total = np.where(left_wins, from_left, from_right) + costs[r]
    out = np.empty(n, dtype=np.int64)
    out[-1] = int(np.argmin(total))
    for r in range(n - 1, 0, -1):
        out[r - 1] = back[r, out[r]]
    return out


def adopt_path(
    left_points: np.ndarray, disparity: np.ndarray, path: DisparityPath, *, min_px: float = 2.0, ratio: float = 0.8,
    max_cost: float = 0.6, min_slope: float = 0.3, near_px: float = 0.5, max_change: float = 2.0,
    rows_ratio: float | None = 0.5,
) -> tuple[np.ndarray, np.ndarray]:
    """``disparity`` (one per left point) with ``path``'s taken over whole stretches where the
    two part: runs of samples more than ``near_px`` apart that somewhere part by more than
    ``min_px``. A run is taken when, over its samples where the thread's |dy/ds| reaches
    ``min_slope`` (along the rows a shift slides the strip along the thread, and the path's
    minima there wander along it; at least two such samples), the path's mean difference
    (`DisparityPath.cost_at`) is at most ``ratio`` times that of ``disparity`` and at most
    ``max_cost`` (the strips match: unrelated ones differ by about 1 to 2, and the least of many
    such differences is still well above that). A run with fewer than two such samples (the
    thread runs along the rows all through it; at least three samples) is weighed over all its
    samples, against the stricter ``rows_ratio`` (None: such runs are left as they are), unless
    it spans all the samples (nothing ties the path to the given disparity): there the path
    follows the anchors beside it and the strips' faint bends, and a disparity
    that rose away from both is told by its strips matching far worse. And only where the
    path's disparity changes by at most ``max_change`` px per px of arc along the run and into
    its neighbours (faster, it jumped to some other stripe of the surface that matched better
    for a few samples: the thread's depth does not). A whole run, so that the disparity does
    not jump where a test passes at one sample and fails at the next (a jump is a spike in
    depth).
    Between samples the change is interpolated along the arc. Returns (disparity, adopted):
    ``adopted`` marks the points nearest the samples taken."""
    points = np.asarray(left_points, dtype=np.float64).reshape(-1, 2)
    current = np.asarray(disparity, dtype=np.float64).reshape(-1)
    if len(path.arc) != len(points):
        raise ValueError(f"the path was found along {len(path.arc)} points, not these {len(points)}")
    adopted = np.zeros(len(current), dtype=bool)
    at = current[path.index]
    apart = np.abs(path.disparity - at)
    steep = np.abs(path.tangent[:, 1]) >= min_slope
    path_cost, given_cost = path.cost, path.cost_at(at)
    take = np.zeros(len(at), dtype=bool)
    arc = path.arc
    sample_arc = arc[path.index]
    rate = np.abs(np.diff(path.disparity)) / np.maximum(np.diff(sample_arc), 1e-9)  # between samples i, i + 1
    parted = np.flatnonzero(np.diff(np.concatenate([[0], (apart > near_px).astype(np.int8), [0]])))
    for lo, hi in zip(parted[::2], parted[1::2]):  # runs [lo, hi)
        run = slice(lo, hi)
        looked = steep[run]
        bar = ratio
        if rows_ratio is not None and hi - lo >= 3 and (lo > 0 or hi < len(at)) and (
            looked.sum() < 2 or path_cost[run][looked].mean() > max_cost
        ):
            # a stretch along the rows, or one whose steep samples match nothing at any disparity
            # (a kink sharper than the strips): all its samples, against the stricter bar
            looked, bar = np.ones(hi - lo, dtype=bool), rows_ratio
        if apart[run].max() <= min_px or looked.sum() < 2 or rate[max(lo - 1, 0):hi].max(initial=0.0) > max_change:
            continue
        mean_path, mean_given = path_cost[run][looked].mean(), given_cost[run][looked].mean()
        take[run] = mean_path <= max_cost and mean_path <= bar * mean_given
    if not take.any():
        return current.copy(), adopted
    adopted[path.index[take]] = True
    change = np.where(take, path.disparity - at, 0.0)
    return current + np.interp(arc, arc[path.index], change), adopted


def repair_disparity(
    left_image: np.ndarray,
    right_image: np.ndarray,
    left_points: np.ndarray,
    disparity: np.ndarray,
    *,
    along_px: float = 6.0,
    across_px: float = 4.0,
    spacing_px: float = 2.0,
    change_cost: float = 0.15,
    min_px: float = 2.0,
    ratio: float = 0.8,
    max_cost: float = 0.6,
    min_slope: float = 0.3,
    suspect_cost: float = 0.6,
    suspect_ratio: float = 4.0,
    reach_px: float = 60.0,
    rows_ratio: float | None = 0.5,
) -> tuple[np.ndarray, np.ndarray]:
    """``disparity`` (one per left point, tip to end) repaired where it has left the thread:
    `disparity_path` and `adopt_path` over the stretches that need a look.

    The strips are first compared at the given disparity only (`strip_costs`, every
    ``spacing_px``). A sample whose difference exceeds both ``suspect_cost`` and
    ``suspect_ratio`` times the median (the images' noise sets the level of a sound match: a few
    hundredths on a clean view, a few tenths on a dark or dim one; where the right trace left the
    thread the given disparity's strips differ 5-300 times the median on the tuning and
    validation scenes, and a lower bar sends the path to half the threads, mostly to their
    ends, where the strip reaches past the thread) is suspect; the path is found
    and weighed over each stretch of the thread within ``reach_px`` of arc of suspect samples
    (merged where they meet), the sound thread on either side anchoring it. Most threads have no
    suspect sample, and then nothing more is computed. Returns (disparity, adopted) as
    `adopt_path` does, over the whole centreline."""
    points = np.asarray(left_points, dtype=np.float64).reshape(-1, 2)
    out = np.asarray(disparity, dtype=np.float64).reshape(-1).copy()
    adopted = np.zeros(len(out), dtype=bool)
    if len(points) < 3 or len(points) != len(out):
        return out, adopted
    arc = arc_length(points)
    index = sample_index(arc, spacing_px)
    now = strip_costs(left_image, right_image, points[index], _tangents(points)[index], out[index][:, None],
                      along_px=along_px, across_px=across_px)[:, 0]
    suspect = index[now > max(suspect_cost, suspect_ratio * float(np.median(now)))]
    if len(suspect) == 0:
        return out, adopted
    # the stretches within reach of a suspect sample, merged where they overlap
    starts = np.searchsorted(arc, arc[suspect] - reach_px, side="left")
    stops = np.searchsorted(arc, arc[suspect] + reach_px, side="right")
    stretches: list[list[int]] = []
    for lo, hi in zip(starts, stops):
        if stretches and lo <= stretches[-1][1]:
            stretches[-1][1] = max(stretches[-1][1], int(hi))
        else:
            stretches.append([int(lo), int(hi)])
    for lo, hi in stretches:
        if hi - lo < 3:
            continue
        path = disparity_path(left_image, right_image, points[lo:hi], out[lo:hi], along_px=along_px, across_px=across_px,
                              spacing_px=spacing_px, change_cost=change_cost)
        out[lo:hi], adopted[lo:hi] = adopt_path(points[lo:hi], out[lo:hi], path, min_px=min_px, ratio=ratio,
                                                 max_cost=max_cost, min_slope=min_slope, rows_ratio=rows_ratio)
    return out, adopted
