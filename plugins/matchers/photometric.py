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

`refine_disparity` is the pure function; the interpolated matcher uses it with ``photometric``.
"""
from __future__ import annotations

import numpy as np
from suturekit.framework.imageops import sample_cubic, to_float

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
) -> tuple[np.ndarray, np.ndarray]:
    """The disparity at each left point (rectified (x, y), ordered along the thread) measured by
    comparing the two rectified images, starting from ``disparity`` (the row matches').

    The images are compared at points ``spacing_px`` apart along the thread. Returns
    (disparity, measured): ``measured`` is True where the images gave the disparity; elsewhere
    the correction (new minus given) is interpolated along the thread from the
    measured points (the given disparity is returned unchanged when fewer than two are).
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
    at = np.unique(np.concatenate([np.searchsorted(arc, np.arange(0.0, arc[-1], spacing_px)), [len(arc) - 1]]))
    points, given, tangent = all_points[at], all_given[at], _tangents(all_points)[at]
    normal = np.column_stack([-tangent[:, 1], tangent[:, 0]])
    along = np.arange(-along_px, along_px + 1e-9, 1.0)
    across = np.arange(-across_px, across_px + 1e-9, across_step_px)
    a, b = (g.ravel() for g in np.meshgrid(along, across, indexing="ij"))
    patch = (points[:, None, :] + a[None, :, None] * tangent[:, None, :] + b[None, :, None] * normal[:, None, :]).astype(np.float32)
    shifts = np.arange(-search_px, search_px + step_px / 2, step_px)
    # every shifted patch at once: (N, K, P) sample points in the right image
    moved = np.repeat(patch[:, None], len(shifts), axis=1)
    moved[..., 0] -= (given[:, None] + shifts[None, :]).astype(np.float32)[..., None]
    # only the images' region round the thread is converted and sampled (a margin for the
    # cubic kernel's reach, so the crop's edges change nothing)
    x0 = int(max(np.floor(min(patch[..., 0].min(), moved[..., 0].min())) - 3, 0))
    y0 = int(max(np.floor(patch[..., 1].min()) - 3, 0))
    x1 = int(np.ceil(max(patch[..., 0].max(), moved[..., 0].max())) + 4)
    y1 = int(np.ceil(patch[..., 1].max()) + 4)
    left_crop, right_crop = to_float(left_image[y0:y1, x0:x1]), to_float(right_image[y0:y1, x0:x1])
    for points_xy in (patch, moved):  # into the crops' pixels, in place (x and y as strided passes)
        points_xy[..., 0] -= np.float32(x0)
        points_xy[..., 1] -= np.float32(y0)
    reference = sample_cubic(left_crop, patch)  # (N, P[, C])
    reference -= reference.mean(axis=1, keepdims=True)
    candidate = sample_cubic(right_crop, moved)  # (N, K, P[, C])
    candidate -= _mean_over_patch(candidate)
    candidate -= reference[:, None]
    candidate *= candidate
    cost = candidate.reshape(len(points), len(shifts), -1).sum(axis=2)
    rows = np.arange(len(points))
    best = np.argmin(cost, axis=1)
    i = np.clip(best, 1, len(shifts) - 2)
    c0, c1, c2 = cost[rows, i - 1], cost[rows, i], cost[rows, i + 1]
    curvature = c0 - 2 * c1 + c2
    offset = np.clip(0.5 * (c0 - c2) / np.where(curvature > 0, curvature, 1.0), -0.5, 0.5)
    measured_disparity = given + shifts[i] + offset * step_px
    measured = (best > 0) & (best < len(shifts) - 1) & (curvature > 0) & (np.abs(tangent[:, 1]) >= min_slope)
    measured_all[at[measured]] = True
    if measured.sum() < 2:
        return all_given.copy(), measured_all
    correction = np.interp(arc, arc[at][measured], (measured_disparity - given)[measured])
    return all_given + correction, measured_all
