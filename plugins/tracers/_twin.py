"""Twin ridges: a thread whose filter response has a ridge along each rim and a valley between.

A dark suture with a specular stripe along its middle (a black or blue thread lit from near the
camera, a few px wide) is dark at its rims and bright on its axis: the dark-line response has two
ridges a thread's width apart and almost nothing on the centreline. Moved onto the nearest ridge
(`ridge_offsets`), the centreline follows one rim, half a thread's width off, and not always the
same rim in the two views — a disparity error that the triangulated length inherits. Where most of
a thread's profiles show a second ridge on the far side of a valley, about as high and within a
thread's width, the centre is midway between the two (`twin_partner`, used by
`refine_centerline`), and the response along the axis is read on the rims (`twin_spread`,
`locate_end`'s ``across_px``).
"""
from __future__ import annotations

import numpy as np

# A second ridge counts when it lies within this many px of the first across the thread (the
# widest threads of the synthetic rigs are ~8 px), reaches this fraction of its height, and the
# profile between them falls below this fraction of the lower one.
TWIN_MAX_SEPARATION_PX = 8.0
TWIN_MIN_RATIO = 0.5
TWIN_MAX_VALLEY = 0.5
# Twin ridges are taken as the thread's shape only where at least this share of its profiles
# show them; a few twin-looking profiles (a crossing line, a shadow beside one stretch) are not.
TWIN_MIN_SHARE = 0.3


def twin_partner(
    profile: np.ndarray, index: np.ndarray, step: float, *, max_separation_px: float = TWIN_MAX_SEPARATION_PX,
    min_ratio: float = TWIN_MIN_RATIO, max_valley: float = TWIN_MAX_VALLEY,
) -> np.ndarray:
    """For each profile (row of ``profile``, samples ``step`` px apart) with its ridge at
    ``index``, the index of the other ridge of a twin, or -1: from the ridge the profile is
    followed down to the first valley on each side, and beyond it the highest sample within
    ``max_separation_px`` of the ridge must be a peak (not still rising at the window's edge),
    at least ``min_ratio`` times the ridge's height, with the valley at most ``max_valley`` times
    the lower of the two. Of two sides that qualify, the higher peak."""
    profile = np.asarray(profile, dtype=np.float64)
    count, size = profile.shape
    rows = np.arange(count)
    columns = np.arange(size)
    reach = max(round(max_separation_px / step), 1)
    ridge = profile[rows, index]
    best = np.full(count, -1)
    best_height = np.full(count, -np.inf)
    valleys = first_valleys(profile, index, reach)
    for side in (-1, 1):
        valley = valleys[side]
        beyond = ((columns[None, :] - valley[:, None]) * side > 0) & ((columns[None, :] - index[:, None]) * side <= reach)
        candidates = np.where(beyond, profile, -np.inf)
        peak = np.argmax(candidates, axis=1)
        height = candidates[rows, peak]
        outward = np.clip(peak + side, 0, size - 1)
        is_peak = beyond.any(axis=1) & (outward != peak) & (profile[rows, outward] < height)
        low = profile[rows, valley]
        ok = is_peak & (ridge > 0) & (height >= min_ratio * ridge) & (low <= max_valley * np.minimum(ridge, height))
        better = ok & (height > best_height)
        best = np.where(better, peak, best)
        best_height = np.where(better, height, best_height)
    return best


def first_valleys(profile: np.ndarray, index: np.ndarray, reach: int) -> dict[int, np.ndarray]:
    """Where a walk down each profile from ``index`` stops on either side (-1, +1): at its first
    step up or the profile's edge, at most ``reach`` samples away."""
    count, size = profile.shape
    columns = np.arange(size)
    rises_right = np.ones((count, size), dtype=bool)
    rises_right[:, :-1] = profile[:, 1:] > profile[:, :-1]
    rises_left = np.ones((count, size), dtype=bool)
    rises_left[:, 1:] = profile[:, :-1] > profile[:, 1:]
    stop_right = np.argmax(rises_right & (columns[None, :] >= index[:, None]), axis=1)
    stop_left = size - 1 - np.argmax((rises_left & (columns[None, :] <= index[:, None]))[:, ::-1], axis=1)
    return {1: np.minimum(stop_right, index + reach), -1: np.maximum(stop_left, index - reach)}


def twin_share(partner: np.ndarray, valid: np.ndarray) -> float:
    """The share of the valid profiles that have a twin ridge."""
    count = int(np.count_nonzero(valid))
    return float(np.count_nonzero(valid & (partner >= 0)) / count) if count else 0.0
