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

from ._twin import (
    TWIN_MAX_SEPARATION_PX,
    TWIN_MIN_SHARE,
    twin_partner,
    twin_share,
)


def _arc_length(points: np.ndarray) -> np.ndarray:
    seg = np.hypot(*np.diff(points, axis=0).T) if len(points) > 1 else np.zeros(0)
    return np.concatenate([[0.0], np.cumsum(seg)])


def cut_at_arc(line: np.ndarray, arc: float) -> np.ndarray:
    """The polyline (N, 2) up to arc length ``arc`` (px), its last point interpolated."""
    line = np.asarray(line, dtype=np.float64)
    s = _arc_length(line)
    k = int(np.searchsorted(s, arc, side="right"))
    if k >= len(line):
        return line
    if k == 0:
        return line[:1]
    t = (arc - s[k - 1]) / max(s[k] - s[k - 1], 1e-12)
    if t <= 1e-9:
        return line[:k]
    return np.vstack([line[:k], line[k - 1] + t * (line[k] - line[k - 1])])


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
    offsets, profile = normal_profiles(points, normals, response, halfwidth, step)
    return peak_offsets(profile, climb(profile), offsets, step)


def normal_profiles(
    points: np.ndarray, normals: np.ndarray, response: np.ndarray, halfwidth: float, step: float = 0.5
) -> tuple[np.ndarray, np.ndarray]:
    """``response`` sampled along each point's normal every ``step`` px over [-halfwidth,
    halfwidth] (cubic): the offsets (2n+1,) and the profiles (N, 2n+1)."""
    n_side = max(int(np.ceil(halfwidth / step)), 1)
    offsets = np.arange(-n_side, n_side + 1) * step
    where = points[:, None, :] + offsets[None, :, None] * normals[:, None, :]
    return offsets, sample_cubic(response, where).astype(np.float64)


def climb(profile: np.ndarray) -> np.ndarray:
    """For each profile (row), the index of the local maximum reached by climbing from the middle."""
    count = profile.shape[1]
    rows = np.arange(len(profile))
    index = np.full(len(profile), count // 2)
    for _ in range(count - 1):
        left = profile[rows, np.maximum(index - 1, 0)]
        right = profile[rows, np.minimum(index + 1, count - 1)]
        here = profile[rows, index]
        move = np.where((right > here) & (right >= left), 1, np.where(left > here, -1, 0))
        if not move.any():
            break
        index = np.clip(index + move, 0, count - 1)
    return index


def peak_offsets(profile: np.ndarray, index: np.ndarray, offsets: np.ndarray, step: float) -> tuple[np.ndarray, np.ndarray]:
    """The sub-pixel offset of the peak at ``index`` in each profile (a parabola through it and
    its two neighbours) and whether it is a strict peak inside the window."""
    rows = np.arange(len(profile))
    last = profile.shape[1] - 1
    inner = (index > 0) & (index < last)
    i = np.clip(index, 1, last - 1)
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
    twins: bool = False,
) -> np.ndarray:
    """Move a traced pixel path onto the thread's centreline with sub-pixel accuracy.

    1. the staircase path is smoothed (Gaussian, σ = ``smoothing`` px along the arc) and resampled
       every ``spacing`` px;
    2. each sample moves along its normal to the ridge of the filter response T (eq. 8): a
       parabola fitted to T sampled across the thread (`ridge_offsets`), within ``halfwidth`` px;
       samples without a peak take the offset interpolated from their neighbours;
    3. the moved points are smoothed again and resampled; steps 2-3 repeat ``iterations`` times,
       the later passes with a narrower window since the points are already close.

    With ``twins``, a thread whose profiles mostly show a second ridge beside the first (a ridge
    along each rim: `_twin`) is decided on in the first pass, and its samples move to the middle
    of their two ridges (those without a second ridge take the offset interpolated from their
    neighbours); the later passes' windows still hold both ridges.

    Returns the centreline (M, 2) float64, ordered as ``path``.
    """
    points = np.asarray(path, dtype=np.float64).reshape(-1, 2)
    if len(points) < 2:
        return points.copy()
    points = resample_polyline(points, spacing)
    points = resample_polyline(smooth_polyline(points, smoothing / spacing), spacing)
    window = float(halfwidth)
    twin: bool | None = None if twins else False
    spread = 0.0
    for _ in range(max(iterations, 0)):
        if len(points) < 3:
            break
        normals = unit_normals(smooth_polyline(points, 2.0 / spacing))
        if twin is False:
            offsets, valid = ridge_offsets(points, normals, response, window)
        else:
            offsets, valid, twin, spread = _twin_offsets(points, normals, response, window, twin)
        offsets = _fill_invalid(offsets, valid)
        points = points + offsets[:, None] * normals
        points = resample_polyline(smooth_polyline(points, smoothing / spacing), spacing)
        window = max(2.0, window / 2, spread + 2.0)
    return points


def _twin_offsets(
    points: np.ndarray, normals: np.ndarray, response: np.ndarray, window: float, twin: bool | None, step: float = 0.5,
) -> tuple[np.ndarray, np.ndarray, bool, float]:
    """`ridge_offsets` that, for a thread of twin ridges (``twin`` True, or None: decided here by
    `TWIN_MIN_SHARE`), gives the middle of each profile's two ridges; also the decision and the
    median half-distance between the ridges (0 for one ridge)."""
    grid, profile = normal_profiles(points, normals, response, max(window, TWIN_MAX_SEPARATION_PX), step)
    lo = int(np.searchsorted(grid, -window - 1e-9))
    inner = profile[:, lo : len(grid) - lo]  # the window the single-ridge rule climbs in
    index = climb(inner) + lo
    first, valid = peak_offsets(profile, index, grid, step)
    partner = twin_partner(profile, index, step)
    if twin is None:
        twin = twin_share(partner, valid) >= TWIN_MIN_SHARE
    if not twin:
        single, valid = peak_offsets(inner, index - lo, grid[lo : len(grid) - lo], step)
        return single, valid, False, 0.0
    second, valid_second = peak_offsets(profile, np.maximum(partner, 0), grid, step)
    both = valid & valid_second & (partner >= 0)
    spread = float(np.median(np.abs(second[both] - first[both])) / 2) if both.any() else 0.0
    return 0.5 * (first + second), both, True, spread


def twin_spread(centerline: np.ndarray, response: np.ndarray, step: float = 0.5) -> float:
    """Half the distance between a thread's twin ridges across its refined centreline (`_twin`):
    the median over the profiles that show them, where at least `TWIN_MIN_SHARE` of them do;
    0 for a thread with one ridge."""
    points = np.asarray(centerline, dtype=np.float64)
    if len(points) < 3:
        return 0.0
    normals = unit_normals(smooth_polyline(points, 2.0))
    return _twin_offsets(points, normals, response, TWIN_MAX_SEPARATION_PX, None, step)[3]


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


def _along(response: np.ndarray, points: np.ndarray, normals: np.ndarray | None, across_px: float) -> np.ndarray:
    """The response at the points (cubic), or with ``across_px`` > 0 the higher of the two read
    that far to either side along the normals."""
    if across_px <= 0 or normals is None:
        return sample_cubic(response, points)
    shift = across_px * normals
    return np.maximum(sample_cubic(response, points - shift), sample_cubic(response, points + shift))


def walk_on_rims(
    centerline: np.ndarray, response: np.ndarray, across_px: float, *, level: float = 0.5, max_px: float = 60.0,
    reference_px: float = 40.0, max_turn_deg: float = 8.0, step: float = 1.0, back_px: float = 6.0,
) -> np.ndarray:
    """A twin-ridged thread's centreline (rims ``across_px`` to either side, `twin_spread`) carried
    on past its end while both rims go on: from ``back_px`` before the end (a trace's last px may
    bend off the axis), heading along the 8 px chord there, steps of ``step`` px, each turning by
    at most ``max_turn_deg`` and shifting across by at most half a px (of the 25 tried, the one
    whose lesser rim reads highest), while the lesser of the two rims' responses stays at or above
    ``level`` times its median over the ``reference_px`` before, at most ``max_px`` in all. The
    arrival time along the two rims differs (one lit more than the other), so the latest pixel,
    where a trace ends, can lie on the slower rim well before the thread's end; the rims
    themselves run on to it. Returns the centreline as it was where the walk ends no farther."""
    points = np.asarray(centerline, dtype=np.float64).reshape(-1, 2)
    if across_px <= 0 or len(points) < 3 or max_px <= 0:
        return points.copy()
    s = _arc_length(points)
    if s[-1] <= back_px + 8.0:
        return points.copy()
    kept = points[: int(np.searchsorted(s, s[-1] - back_px, side="right"))]
    normals = unit_normals(smooth_polyline(points, 2.0))[: len(kept)]
    ref = s[: len(kept)] >= s[len(kept) - 1] - reference_px
    shift = across_px * normals[ref]
    ridge = float(np.median(np.minimum(sample_cubic(response, kept[ref] - shift), sample_cubic(response, kept[ref] + shift))))
    if ridge <= 0:
        return points.copy()
    chord = kept[-1] - kept[int(np.searchsorted(s, s[len(kept) - 1] - 8.0))]
    norm = np.hypot(*chord)
    if norm == 0:
        return points.copy()
    heading = chord / norm
    turns = np.radians(np.repeat(np.linspace(-max_turn_deg, max_turn_deg, 5), 5))
    c, sn = np.cos(turns), np.sin(turns)
    sideways = np.tile(np.linspace(-0.5, 0.5, 5), 5)
    at, added, walked = kept[-1], [], 0.0
    while walked < max_px + back_px:
        ways = np.column_stack([c * heading[0] - sn * heading[1], sn * heading[0] + c * heading[1]])
        across = np.column_stack([-ways[:, 1], ways[:, 0]])
        ahead = at + step * ways + sideways[:, None] * across
        reads = np.minimum(sample_cubic(response, ahead - across_px * across), sample_cubic(response, ahead + across_px * across))
        best = int(np.argmax(reads))
        if reads[best] < level * ridge:
            break
        walked += float(np.hypot(*(ahead[best] - at)))
        at, heading = ahead[best], ways[best]
        added.append(at)
    if walked <= back_px:
        return points.copy()
    return np.vstack([kept, *added])


def rim_response(line: np.ndarray, response: np.ndarray, across_px: float) -> np.ndarray:
    """Along a polyline with twin ridges ``across_px`` to either side (`twin_spread`), the higher
    of the two responses read there (cubic), not the valley on its axis."""
    points = np.asarray(line, dtype=np.float64).reshape(-1, 2)
    return _along(response, points, unit_normals(smooth_polyline(points, 2.0)), across_px)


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
    across_px: float = 0.0,
    inset_floor: float = 0.0,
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
    end it lies ρ past the centreline's end; the end is put ``inset``·(ρ - ``inset_floor``) back
    inside (never outside): ``inset_floor`` (px) is the part of ρ that is the filter's own blur
    rather than the thread, as what lies past a real end (its rounded cap, a puncture) grows with
    the thread's width, not with the blur. The centreline is cut at the end or extended straight
    to it. If the response never falls, the end is kept.
    """
    points = np.asarray(centerline, dtype=np.float64)
    if len(points) < 3:
        return points.copy()
    s = _arc_length(points)
    length = s[-1]
    ref = (s >= length - search_px - reference_px) & (s <= length - search_px)
    if ref.sum() < 3:
        ref = np.ones(len(points), dtype=bool)
    normals = unit_normals(smooth_polyline(points, 2.0)) if (inset > 0 or across_px > 0) else None
    values = _along(response, points, normals, across_px)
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
    axis_normals = None
    if normals is not None and across_px > 0:
        axis_normals = np.empty_like(axis)
        axis_normals[inside, 0] = np.interp(axis_s[inside], s, normals[:, 0])
        axis_normals[inside, 1] = np.interp(axis_s[inside], s, normals[:, 1])
        axis_normals[~inside] = normals[-1]
    profile = _along(response, axis, axis_normals, across_px)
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
        rho = ridge_halfwidth(points[ref], normals[ref], response, level=level)
        end_s = max(end_s - inset * max(rho - inset_floor, 0.0), axis_s[start])
    if end_s <= length:
        end_point = np.array([np.interp(end_s, s, points[:, 0]), np.interp(end_s, s, points[:, 1])])
    else:
        end_point = points[-1] + (end_s - length) * tangent
    keep = s < end_s - 1e-9
    return np.vstack([points[keep], end_point])
