"""Polyline helpers shared by the matchers: arc length, resampling, local slope, row crossings.

All functions take and return float64 numpy arrays of (x, y) pixel positions, ordered tip to end.
"""
from __future__ import annotations

import numpy as np


def clean_polyline(points: np.ndarray) -> np.ndarray:
    """Drop non-finite samples and repeated consecutive samples (zero-length segments)."""
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    pts = pts[np.all(np.isfinite(pts), axis=1)]
    if len(pts) < 2:
        return pts
    keep = np.concatenate([[True], np.any(np.diff(pts, axis=0) != 0.0, axis=1)])
    return pts[keep]


def near_polyline(points: np.ndarray, polyline: np.ndarray, radius: float) -> np.ndarray:
    """(N,) bool: whether each of ``points`` (N, 2) lies within ``radius`` of the polyline
    (M, 2), i.e. ``point_to_polyline_distances(points, polyline) <= radius``
    (`suturekit.framework.scoring`), with the same arithmetic for each point and segment, but
    only for the segments whose bounding box, grown by the radius and a pixel (rounding), holds
    the point: a thread's centreline has a few such segments near a point, not all of them."""
    points = np.asarray(points, np.float64).reshape(-1, 2)
    polyline = np.asarray(polyline, np.float64).reshape(-1, 2)
    if len(polyline) == 0:
        raise ValueError("the polyline has no points")
    if len(polyline) == 1:
        return np.linalg.norm(points - polyline[0], axis=1) <= radius
    start, end = polyline[:-1], polyline[1:]
    step = end - start
    length_sq = np.maximum((step * step).sum(axis=1), 1e-300)
    reach = float(radius) + 1.0
    low, high = np.minimum(start, end) - reach, np.maximum(start, end) + reach
    out = np.zeros(len(points), dtype=bool)
    block = max(1, 2_000_000 // len(start))  # bounds the (block, M) box tests
    for first in range(0, len(points), block):
        p = points[first:first + block]
        inside = np.all((p[:, None, :] >= low[None]) & (p[:, None, :] <= high[None]), axis=2)
        which, segment = np.nonzero(inside)
        rel = p[which] - start[segment]
        t = np.clip((rel * step[segment]).sum(axis=1) / length_sq[segment], 0.0, 1.0)
        gap = rel - t[:, None] * step[segment]
        close = np.sqrt((gap * gap).sum(axis=1)) <= radius
        out[first + which[close]] = True
    return out


def arc_length(points: np.ndarray) -> np.ndarray:
    """Cumulative arc length at each sample (0 at the first)."""
    seg = np.linalg.norm(np.diff(points, axis=0), axis=1)
    return np.concatenate([[0.0], np.cumsum(seg)])


def point_at_arc(points: np.ndarray, arc: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Positions at arc lengths ``s`` (clipped to the polyline), interpolating between samples."""
    s = np.clip(np.asarray(s, dtype=np.float64), arc[0], arc[-1])
    return np.column_stack([np.interp(s, arc, points[:, 0]), np.interp(s, arc, points[:, 1])])


def resample_by_count(points: np.ndarray, count: int) -> tuple[np.ndarray, np.ndarray]:
    """``count`` points evenly spaced in arc length, both ends included; returns (points, arc)."""
    arc = arc_length(points)
    s = np.linspace(0.0, arc[-1], count)
    return point_at_arc(points, arc, s), s


def resample_by_spacing(points: np.ndarray, spacing: float) -> tuple[np.ndarray, np.ndarray]:
    """Points every ``spacing`` along the arc, both ends included; returns (points, arc)."""
    arc = arc_length(points)
    count = max(int(np.ceil(arc[-1] / spacing - 1e-9)) + 1, 2)
    return resample_by_count(points, count)


def vertical_slope(points: np.ndarray, arc: np.ndarray, s: np.ndarray, window: float) -> np.ndarray:
    """dy/ds at arc lengths ``s``, signed (tip to end): the chord from ``s - window`` to ``s + window``.

    The sine of the thread's angle to the image rows; near 0 where it runs horizontally, where a
    row meets it at a grazing angle and row matching is ill-conditioned. A chord over a window
    (rather than one segment) keeps pixel-level jitter of a traced centreline from mattering.
    """
    lo = point_at_arc(points, arc, np.asarray(s) - window)
    hi = point_at_arc(points, arc, np.asarray(s) + window)
    chord = hi - lo
    length = np.linalg.norm(chord, axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        slope = chord[:, 1] / length
    return np.where(length > 0, slope, 0.0)


def row_crossings(points: np.ndarray, arc: np.ndarray, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Every sub-pixel crossing of each row ``rows[k]`` (y = const) with the polyline.

    Returns ``(row_index, x, s)``: for each crossing the index into ``rows``, the interpolated x
    and the arc length along the polyline. Each segment counts its start row but not its end
    row, so a row through a sample is counted once; segments along a row are skipped (their end
    samples' neighbours give the crossing). A row exactly through the very last sample is not
    counted (every segment leaves out its end row).
    """
    rows = np.asarray(rows, dtype=np.float64)
    y0, y1 = points[:-1, 1], points[1:, 1]
    lo, hi = np.minimum(y0, y1), np.maximum(y0, y1)
    order = np.argsort(rows, kind="stable")
    sorted_rows = rows[order]
    # Each segment takes the rows from its start row up to, not including, its end row: rising,
    # [y0, y1); falling, (y1, y0]. A shared sample is then counted once, turning point or not.
    first = np.searchsorted(sorted_rows, lo, side="left")
    last = np.searchsorted(sorted_rows, hi, side="left")
    last = np.where(y0 > y1, np.searchsorted(sorted_rows, hi, side="right"), last)
    first = np.where(y0 > y1, np.searchsorted(sorted_rows, lo, side="right"), first)
    counts = np.where(y1 != y0, np.maximum(last - first, 0), 0)
    total = int(counts.sum())
    if total == 0:
        empty = np.empty(0)
        return empty.astype(np.intp), empty, empty
    seg = np.repeat(np.arange(len(y0)), counts)
    offsets = np.arange(total) - np.repeat(np.cumsum(counts) - counts, counts)
    row_idx = order[np.repeat(first, counts) + offsets]
    v = rows[row_idx]
    t = (v - y0[seg]) / (y1[seg] - y0[seg])
    x = points[seg, 0] + t * (points[seg + 1, 0] - points[seg, 0])
    s = arc[seg] + t * (arc[seg + 1] - arc[seg])
    return row_idx, x, s
