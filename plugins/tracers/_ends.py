"""Choosing the far end among several candidates: the one whose way down to the tip follows the
thread the farthest.

The arrival map alone ranks ends by time, and on a faint or cluttered thread the latest pixel is
often not the end: a slow blob beside the thread, clutter joined to it, or a patch the front
walk wandered into. Each candidate end's way down to the tip is a path; the part of it that is
still thread (`thread_extent`, against the thread's response measured on a reference path) has a
length, and the end whose path carries the thread farthest wins. The thread does not branch, so
the longest thread-carrying way down is the whole thread; clutter joined to it gives shorter
ones (cut where the response changes), and a short cut through background is off the mask.
"""
from __future__ import annotations

from collections.abc import Callable, Iterable

import numpy as np
from scipy import ndimage

from ._centerline import polyline_length, refine_centerline, resample_polyline, smooth_polyline
from ._corner import first_corner
from ._extent import thread_extent, thread_profile
from ._thread import off_thread_fraction


def arrival_peaks(time: np.ndarray, pixels: np.ndarray, radius: int, count: int) -> list[tuple[int, int]]:
    """The ``pixels`` whose arrival time is the largest within ``radius`` (a square window)
    among ``pixels``: the ends of the branches the front took, one per ``radius`` (pixels tied
    for the latest time within it are one end). The latest ``count`` first."""
    use = pixels & np.isfinite(time)
    cols, rows = np.flatnonzero(use.any(axis=0)), np.flatnonzero(use.any(axis=1))
    if len(cols) == 0:
        return []
    x0, y0 = int(cols[0]), int(rows[0])  # only the pixels' bounding box needs filtering
    box = (slice(y0, int(rows[-1]) + 1), slice(x0, int(cols[-1]) + 1))
    values = np.where(use[box], time[box], -np.inf)
    peak = ndimage.maximum_filter(values, size=2 * radius + 1, mode="constant", cval=-np.inf)
    ys, xs = np.nonzero((values == peak) & np.isfinite(values))
    kept: list[tuple[int, int]] = []
    for i in np.argsort(-values[ys, xs], kind="stable"):
        x, y = int(xs[i]) + x0, int(ys[i]) + y0
        # pixels tied for one branch's latest time: keep one
        if all(max(abs(x - kx), abs(y - ky)) > radius for kx, ky in kept):
            kept.append((x, y))
            if len(kept) == count:
                break
    return kept


def _smooth_path(contour: np.ndarray) -> np.ndarray:
    points = resample_polyline(np.asarray(contour, dtype=np.float64), 1.0)
    return smooth_polyline(points, 2.0) if len(points) > 2 else points


def thread_length(
    contour: np.ndarray, response: np.ndarray, *, typical: float, halfwidth: float, level: float,
    max_turn_deg: float = 45.0, max_widening: float = 0.0,
) -> float:
    """The arc length (px) of the part of a tip → end pixel path that is still thread: moved
    onto the ridge (`refine_centerline`), up to its first corner sharper than ``max_turn_deg``
    (`first_corner`; a thread does not turn that sharply within a few widths, clutter
    networks do), and there up to where the thread's response ends (`thread_extent` against the
    reference mass ``typical``, with ``max_widening``)."""
    points = refine_centerline(contour, response, iterations=1)
    if len(points) < 2:
        return 0.0
    corner = first_corner(points, max_turn_deg=max_turn_deg)
    if corner is not None:
        points = points[: max(int(corner), 1) + 1]
    last = thread_extent(
        points, response, level=level, typical=typical, halfwidth=halfwidth, max_widening=max_widening
    )
    return polyline_length(points[: last + 1])


def longest_thread(
    candidates: Iterable[tuple[tuple[int, int], float]],
    way_down: Callable[[tuple[int, int]], np.ndarray],
    response: np.ndarray,
    mask: np.ndarray,
    *,
    reference: np.ndarray,
    level: float,
    max_off_thread: float,
    bridge_px: int,
    max_turn_deg: float = 45.0,
    max_widening: float = 0.0,
) -> tuple[tuple[int, int], np.ndarray] | None:
    """Among ``candidates`` — (end, handicap px) pairs, the preferred end first with handicap 0 —
    the one whose way down to the tip (``way_down(end)`` → pixel path tip → end) carries the
    thread the farthest less its handicap (`thread_length` against the median mass along the
    ``reference`` path, up to its first corner sharper than ``max_turn_deg``); a way down more
    than ``max_off_thread`` off the mask (the fraction of its pixels farther than ``bridge_px``
    from it) does not count. The first of equals wins. Returns (end, path), or None if no
    candidate's way down stays on the thread."""
    mass, _, halfwidth = thread_profile(_smooth_path(reference), response)
    typical = float(np.median(mass)) if len(mass) else 0.0
    best = None
    seen = set()
    for end, handicap in candidates:
        if any(max(abs(end[0] - x), abs(end[1] - y)) <= 2 for x, y in seen):
            continue  # the same end (within 2 px) was weighed already
        seen.add(end)
        path = way_down(end)
        if len(path) < 2:
            continue
        if best is not None and 1.1 * polyline_length(path.astype(np.float64)) - handicap <= best[0]:
            continue  # too short to win even if all of it is thread (the refined path is shorter)
        if off_thread_fraction(path, mask, bridge_px) > max_off_thread:
            continue
        length = thread_length(
            path, response, typical=typical, halfwidth=halfwidth, level=level, max_turn_deg=max_turn_deg,
            max_widening=max_widening,
        )
        score = length - handicap
        if best is None or score > best[0]:
            best = (score, end, path)
    return None if best is None else (best[1], best[2])
