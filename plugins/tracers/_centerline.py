"""From a traced pixel path to the thread's sub-pixel centreline (Section IV-C: the key points
"repositioned to the centerline of the suture body", Algorithm 2 line 17).

`refine_centerline` smooths and resamples the staircase pixel path, then moves every sample across
the thread onto the ridge of the filter response (a parabola through the response sampled along
the local normal), smooths lightly and resamples at about 1 px. `locate_end` places the far end
where the response along the thread's axis falls to a fraction of the thread's ridge level.

Polylines are (N, 2) float64 arrays of (x, y) pixels, x the column and y the row.
"""
from __future__ import annotations

import numpy as np
from scipy import ndimage
from suturekit.framework.imageops import sample_cubic
from suturekit.framework.reconstruct import polyline_length  # noqa: F401 - part of this module's surface


def _arc_length(points: np.ndarray) -> np.ndarray:
    seg = np.hypot(*np.diff(points, axis=0).T) if len(points) > 1 else np.zeros(0)
    return np.concatenate([[0.0], np.cumsum(seg)])


def resample_polyline(points: np.ndarray, spacing: float = 1.0, count: int | None = None) -> np.ndarray:
    """Resample a polyline at equal arc-length steps, keeping both end points.

    ``count`` gives the number of samples; otherwise the step is as close to ``spacing`` as the
    length allows.
    """
    points = np.asarray(points, dtype=np.float64)
    s = _arc_length(points)
    keep = np.concatenate([[True], np.diff(s) > 1e-12])  # drop repeated points
    points, s = points[keep], s[keep]
    if len(points) < 2:
        return points.copy()
    if count is None:
        count = max(int(np.round(s[-1] / spacing)), 1) + 1
    count = max(int(count), 2)
    targets = np.linspace(0.0, s[-1], count)
    return np.column_stack([np.interp(targets, s, points[:, 0]), np.interp(targets, s, points[:, 1])])


def smooth_polyline(points: np.ndarray, sigma: float) -> np.ndarray:
    """Gaussian smoothing along the polyline (in samples), ends fixed.

    The polyline is extended past each end by point reflection (2·p₀ − pₖ), so straight ends stay
    straight and the end points do not shrink inwards.
    """
    points = np.asarray(points, dtype=np.float64)
    if sigma <= 0 or len(points) < 3:
        return points.copy()
    pad = min(int(np.ceil(4 * sigma)), len(points) - 1)
    head = 2 * points[0] - points[pad:0:-1]
    tail = 2 * points[-1] - points[-2 : -pad - 2 : -1]
    extended = np.concatenate([head, points, tail])
    smoothed = ndimage.gaussian_filter1d(extended, sigma, axis=0, mode="nearest")
    out = smoothed[pad : pad + len(points)]
    out[0], out[-1] = points[0], points[-1]
    return out


def unit_normals(points: np.ndarray) -> np.ndarray:
    """Unit normals (the tangent turned by +90°) of a polyline, (N, 2)."""
    tangent = np.gradient(points, axis=0) if len(points) > 1 else np.array([[1.0, 0.0]])
    norm = np.hypot(tangent[:, 0], tangent[:, 1])
    norm[norm == 0] = 1.0
    tangent = tangent / norm[:, None]
    return np.column_stack([-tangent[:, 1], tangent[:, 0]])


def sample_bilinear(field: np.ndarray, points: np.ndarray) -> np.ndarray:
    """``field`` at sub-pixel (x, y) points, bilinear; points outside read the nearest edge."""
    points = np.asarray(points, dtype=np.float64)
    shape = points.shape[:-1]
    flat = points.reshape(-1, 2)
    values = ndimage.map_coordinates(
        np.asarray(field, dtype=np.float32), [flat[:, 1], flat[:, 0]], order=1, mode="nearest"
    )
    return values.reshape(shape)


def ridge_offsets(
    points: np.ndarray, normals: np.ndarray, response: np.ndarray, halfwidth: float, step: float = 0.5
) -> tuple[np.ndarray, np.ndarray]:
    """Signed distance along each normal from the point to the ridge of ``response``.

    The response is sampled along the normal at ``step`` px over [-halfwidth, halfwidth]; from the
    middle sample the profile is climbed to the nearest local maximum (so a neighbouring strand
    of the thread, or another structure within the window, cannot pull the point over), and a
    parabola through that maximum and its two neighbours gives the sub-pixel peak. Returns
    (offsets, valid): valid is False where no strict peak was found inside the window.
    """
    n_side = max(int(np.ceil(halfwidth / step)), 1)
    offsets = np.arange(-n_side, n_side + 1) * step
    where = points[:, None, :] + offsets[None, :, None] * normals[:, None, :]
    profile = sample_cubic(response, where).astype(np.float64)  # (N, 2n+1)
    rows = np.arange(len(points))
    index = np.full(len(points), n_side)
    for _ in range(2 * n_side):
        left = profile[rows, np.maximum(index - 1, 0)]
        right = profile[rows, np.minimum(index + 1, 2 * n_side)]
        here = profile[rows, index]
        move = np.where((right > here) & (right >= left), 1, np.where(left > here, -1, 0))
        if not move.any():
            break
        index = np.clip(index + move, 0, 2 * n_side)
    inner = (index > 0) & (index < 2 * n_side)
    i = np.clip(index, 1, 2 * n_side - 1)
    a, b, c = profile[rows, i - 1], profile[rows, i], profile[rows, i + 1]
    curvature = a - 2 * b + c
    valid = inner & (curvature < 0) & (b > 0)
    safe = np.where(valid, curvature, -1.0)
    delta = np.clip(0.5 * (a - c) / safe, -0.5, 0.5)
    return np.where(valid, offsets[i] + delta * step, 0.0), valid


def _fill_invalid(values: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Replace invalid entries by linear interpolation between valid neighbours (0 if none)."""
    if valid.all():
        return values
    if not valid.any():
        return np.zeros_like(values)
    idx = np.arange(len(values))
    return np.interp(idx, idx[valid], values[valid])


def refine_centerline(
    path: np.ndarray,
    response: np.ndarray,
    *,
    spacing: float = 1.0,
    smoothing: float = 2.0,
    halfwidth: float = 6.0,
    iterations: int = 2,
) -> np.ndarray:
    """Move a traced pixel path onto the thread's centreline with sub-pixel accuracy.

    1. the staircase path is smoothed (Gaussian, σ = ``smoothing`` px along the arc) and resampled
       every ``spacing`` px;
    2. each sample moves along its normal to the ridge of the filter response T (eq. 8): a
       parabola fitted to T sampled across the thread (`ridge_offsets`), within ``halfwidth`` px;
       samples without a peak take the offset interpolated from their neighbours;
    3. the moved points are smoothed again and resampled; steps 2-3 repeat ``iterations`` times,
       the later passes with a narrower window since the points are already close.

    Returns the centreline (M, 2) float64, ordered as ``path``.
    """
    points = np.asarray(path, dtype=np.float64).reshape(-1, 2)
    if len(points) < 2:
        return points.copy()
    points = resample_polyline(points, spacing)
    points = resample_polyline(smooth_polyline(points, smoothing / spacing), spacing)
    window = float(halfwidth)
    for _ in range(max(iterations, 0)):
        if len(points) < 3:
            break
        normals = unit_normals(smooth_polyline(points, 2.0 / spacing))
        offsets, valid = ridge_offsets(points, normals, response, window)
        offsets = _fill_invalid(offsets, valid)
        points = points + offsets[:, None] * normals
        points = resample_polyline(smooth_polyline(points, smoothing / spacing), spacing)
        window = max(2.0, window / 2)
    return points


def ridge_halfwidth(
    points: np.ndarray, normals: np.ndarray, response: np.ndarray, *, level: float = 0.5,
    halfwidth: float = 8.0, step: float = 0.25,
) -> float:
    """The response's half-width across the thread: the median over the points of half the width
    of the run of the profile along the normal that stays at or above ``level`` times its peak."""
    if len(points) == 0:
        return 0.0
    offsets = np.arange(-halfwidth, halfwidth + step / 2, step)
    profile = sample_cubic(response, points[:, None, :] + offsets[None, :, None] * normals[:, None, :])
    peak = profile.max(axis=1, keepdims=True)
    above = profile >= level * np.maximum(peak, 1e-12)
    # the run through the profile's peak (not other structures further out in the window)
    index = np.argmax(profile, axis=1)
    widths = []
    for row, i in zip(above, index):
        lo = i
        while lo > 0 and row[lo - 1]:
            lo -= 1
        hi = i
        while hi < len(row) - 1 and row[hi + 1]:
            hi += 1
        widths.append((hi - lo + 1) * step)
    return float(np.median(widths)) / 2


def locate_end(
    centerline: np.ndarray,
    response: np.ndarray,
    *,
    level: float = 0.5,
    inset: float = 1.0,
    search_px: float = 12.0,
    extend_px: float = 10.0,
    reference_px: float = 40.0,
    hold_px: float = 2.0,
    step: float = 0.25,
    last_fall: bool = False,
) -> np.ndarray:
    """Place the far end of a centreline where the thread ends along its axis.

    The thread's ridge level R is the median response on the centreline over the ``reference_px``
    before the last ``search_px``. From ``search_px`` before the current end (or, if the response
    there is already below ``level``·R, from the last point above it) the response is followed
    outwards along the centreline and then straight on along the end tangent for ``extend_px``,
    to where it falls below ``level``·R and stays below for ``hold_px`` (linear interpolation
    between samples).

    That is where the response's half-level contour closes round the end. The contour wraps the
    thread's body and its blur alike on every side, so across the thread it lies a half-width ρ
    from the centreline (`ridge_halfwidth`, measured on the same stretch), and round the rounded
    end it lies ρ past the centreline's end; with ``cap`` the end is put ρ back inside. The
    centreline is cut at the end or extended straight to it. If the response never falls, the
    end is kept.
    """
    points = np.asarray(centerline, dtype=np.float64)
    if len(points) < 3:
        return points.copy()
    s = _arc_length(points)
    length = s[-1]
    ref = (s >= length - search_px - reference_px) & (s <= length - search_px)
    if ref.sum() < 3:
        ref = np.ones(len(points), dtype=bool)
    values = sample_cubic(response, points)
    ridge = float(np.median(values[ref]))
    if ridge <= 0:
        return points.copy()
    threshold = level * ridge
    # the axis: the centreline from its start, then straight on along the end tangent
    back = points[-1] - points[np.searchsorted(s, max(length - 4.0, 0.0))]
    norm = np.hypot(*back)
    tangent = back / norm if norm > 0 else np.array([1.0, 0.0])
    axis_s = np.arange(0.0, length + extend_px + step / 2, step)
    inside = axis_s <= length
    axis = np.empty((len(axis_s), 2))
    axis[inside, 0] = np.interp(axis_s[inside], s, points[:, 0])
    axis[inside, 1] = np.interp(axis_s[inside], s, points[:, 1])
    axis[~inside] = points[-1] + (axis_s[~inside] - length)[:, None] * tangent
    profile = sample_cubic(response, axis)
    above = profile >= threshold
    start = int(np.searchsorted(axis_s, max(length - search_px, 0.0)))
    if not above[start]:
        earlier = np.flatnonzero(above[:start])
        if len(earlier) == 0:
            return points.copy()
        start = int(earlier[-1])
    hold = max(round(hold_px / step), 1)
    # a sample below the level, with the next `hold` samples (those there are) below too
    below = ~above[start:]
    run = np.convolve(below[::-1].astype(int), np.ones(hold, int), mode="full")[: len(below)][::-1]
    stays = below & ((run >= hold) | (np.arange(len(below)) > len(below) - hold))
    if last_fall:
        # the last fall: after the last sample above the level, so a faint stretch just before
        # a brighter end does not end the thread early
        falls = np.flatnonzero(stays[1:] & ~below[:-1]) + 1
        found = falls[-1:] if len(falls) else np.flatnonzero(stays)
    else:
        found = np.flatnonzero(stays)
    if len(found) == 0:
        return points.copy()
    j = start + int(found[0])  # first sample below; j - 1 is above
    v0, v1 = profile[j - 1], profile[j]
    end_s = axis_s[j - 1] + ((v0 - threshold) / (v0 - v1) if v0 != v1 else 0.0) * step
    if inset > 0:
        normals = unit_normals(smooth_polyline(points, 2.0))
        rho = ridge_halfwidth(points[ref], normals[ref], response, level=level)
        end_s = max(end_s - inset * rho, axis_s[start])
    if end_s <= length:
        end_point = np.array([np.interp(end_s, s, points[:, 0]), np.interp(end_s, s, points[:, 1])])
    else:
        end_point = points[-1] + (end_s - length) * tangent
    keep = s < end_s - 1e-9
    return np.vstack([points[keep], end_point])
