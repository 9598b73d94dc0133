"""Where curvilinear strokes end: proposals for the tip refiner that do not come from the LSTM.

The CNN + LSTM sees the image at 640x480; where a clutter stroke touches the thread near its
free end (the noise scenario) it may propose nothing within a box of the tip, and then the
refiner never looks there. The free end is always the end of a line in the image, so the ends of
the longest lines are a second, model-free source of candidates (`ridge_end_points`). They are
many in a cluttered view, and the refiner, trained on the LSTM's proposals, takes some of them
for tips; so the detector looks at them only where the two views' reconciled tips are in doubt
(`suturekit.plugins.detectors.lstm.LSTMParams.ridge_fallback`).

The line map is a two-scale Hessian measure (the filters' `hessian`) on the image shrunk by two
(either polarity: the larger eigenvalue for a dark line, minus the smaller for a bright one, less
half the other's magnitude so that blobs score low), scale-normalised (sigma squared). Its strongest pixels
(above ``level`` of the 99.5th percentile) are closed (holes up to ``max_hole_px`` filled: a
dark thread with a specular stripe on its axis is a tube, whose skeleton would be a loop
without an end) and thinned; a skeleton pixel with exactly one neighbour is an end.

The same skeleton gives the detector's ``thread_points`` (`thread_path_points`), which it looks at
in every view: the longest path through it (`longest_path`) is the thread's, and points along its
two ends and where its grey steps are proposals.
"""
from __future__ import annotations

import cv2
import numpy as np
from skimage.morphology import skeletonize
from suturekit.plugins.filters import eigen_terms, hessian

SHRINK = 2  # the line map is computed at half resolution (the thread stays at least a pixel wide)
SIGMAS = (1.5, 3.0)  # Gaussian scales at half resolution: 3 and 6 px at full resolution
LONGEST_LINES = 4  # `ridge_end_points`: the ends of this many longest lines (the detector's line-end fallback)
MIN_STRENGTH = 1e-3  # below this (a grey step of about 0.01) the strongest pixels are rounding, not lines


def line_strength(gray: np.ndarray, sigmas: tuple[float, ...] = SIGMAS) -> np.ndarray:
    """Scale-normalised Hessian line measure of a float32 grey image (HxW), either polarity, >= 0
    (the filters' Gaussian-derivative `hessian`, eigenvalues mean ± radius)."""
    gray = np.ascontiguousarray(gray, np.float32)
    best = np.zeros(gray.shape, np.float32)
    for sigma in sigmas:
        mean, radius = eigen_terms(*hessian(gray, sigma))
        large, small = mean + radius, mean - radius
        # a dark line: large >> 0 across it, small ~ 0 along it; a bright line: small << 0
        strength = np.maximum(large - 0.5 * np.abs(small), -small - 0.5 * np.abs(large)) * np.float32(sigma**2)
        np.maximum(best, strength, out=best)
    return best


def fill_holes(mask: np.ndarray, max_hole_px: int) -> np.ndarray:
    """``mask`` (bool) with every background region (4-connected) of at most ``max_hole_px``
    pixels filled."""
    _, labels, stats, _ = cv2.connectedComponentsWithStats((~mask).astype(np.uint8), connectivity=4)
    small = stats[:, cv2.CC_STAT_AREA] <= max_hole_px
    small[0] = False  # label 0: the mask's own pixels
    return mask | small[labels]


def ridge_end_points(
    gray: np.ndarray | None,
    *,
    components: int = LONGEST_LINES,
    level: float = 0.25,
    max_hole_px: int = 100,
    min_length_px: int = 15,
    lines: tuple[np.ndarray, np.ndarray] | None = None,
) -> np.ndarray:
    """(N, 2) float64 (x, y) in ``gray``'s pixels: the ends of the ``components`` longest lines
    (skeleton components of at least ``min_length_px`` pixels at half resolution), longest first.
    ``gray``: float32 HxW; the line map's strongest pixels (above ``level`` x its 99.5th
    percentile) form the lines. ``lines``: `line_skeleton` of ``gray`` with at least
    ``components`` longest lines, where the caller has it (``gray``, ``level`` and
    ``max_hole_px`` are then not used)."""
    skeleton = (lines if lines is not None else line_skeleton(gray, level=level, max_hole_px=max_hole_px, longest=components))[1]
    count, labels, stats, _ = cv2.connectedComponentsWithStats(skeleton.astype(np.uint8), connectivity=8)
    if count <= 1:
        return np.zeros((0, 2))
    sizes = stats[1:, cv2.CC_STAT_AREA]
    longest = [c + 1 for c in np.argsort(-sizes, kind="stable")[:components] if sizes[c] >= min_length_px]
    neighbours = cv2.filter2D(skeleton.astype(np.float32), -1, np.ones((3, 3), np.float32), borderType=cv2.BORDER_CONSTANT)
    ys, xs = np.nonzero(skeleton & (neighbours == 2))  # itself and one neighbour
    owner = labels[ys, xs]
    points = np.concatenate([np.column_stack([xs, ys])[owner == label] for label in longest] or [np.zeros((0, 2))])
    # half-resolution pixel centres back to the image's (cv2.resize's mapping)
    return (points.astype(np.float64) + 0.5) * SHRINK - 0.5


def line_skeleton(gray: np.ndarray, *, level: float = 0.25, max_hole_px: int = 100,
                  longest: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """``gray`` (float32 HxW) shrunk to half resolution and its thinned line map there (bool):
    the line map's strongest pixels, above ``level`` x its 99.5th percentile, holes up to
    ``max_hole_px`` filled (see the module's doc); no pixel where the image has no lines. With
    ``longest``, only the lines that could be among the ``longest`` with the most skeleton pixels
    are thinned (`thin_longest`): those ``longest`` are the same pixels as in the whole skeleton."""
    gray = np.asarray(gray, np.float32)
    h, w = gray.shape
    if h < 4 * SHRINK or w < 4 * SHRINK:  # too small for the line map's scales
        return np.zeros((h // SHRINK, w // SHRINK), np.float32), np.zeros((h // SHRINK, w // SHRINK), bool)
    small = cv2.resize(gray, (w // SHRINK, h // SHRINK), interpolation=cv2.INTER_AREA)
    strength = line_strength(small)
    top = float(np.percentile(strength, 99.5))
    if top <= MIN_STRENGTH:
        return small, np.zeros(small.shape, bool)
    mask = fill_holes(strength > level * top, max_hole_px)
    return small, skeletonize(mask) if longest is None else thin_longest(mask, longest)


def thin_longest(mask: np.ndarray, longest: int) -> np.ndarray:
    """The skeleton (skimage's `skeletonize`) of the 8-connected components of ``mask`` (bool)
    that may hold one of the ``longest`` skeleton components with the most pixels: the components
    are thinned one by one, largest area first, each in its own box, until the next one's area
    (which bounds its skeleton's size) falls below the ``longest``-th largest skeleton component
    so far. Thinning is local (a pixel's fate depends on its 3x3 neighbourhood, where no other
    component lies), so each thinned component is exactly its part of the whole skeleton, and the
    ``longest`` largest skeleton components (ties included) are those of the whole; the smaller
    ones, many in a textured view and most of the work, are left out."""
    mask = np.asarray(mask, bool)
    out = np.zeros(mask.shape, bool)
    count, labels, stats, _ = cv2.connectedComponentsWithStats(mask.astype(np.uint8), connectivity=8)
    sizes: list[int] = []  # the pixel counts of the skeleton components found so far
    for label in np.argsort(-stats[1:, cv2.CC_STAT_AREA], kind="stable") + 1:
        if len(sizes) >= longest and stats[label, cv2.CC_STAT_AREA] < sorted(sizes)[-longest]:
            break
        x, y, w, h = stats[label, :4]
        piece = skeletonize(labels[y:y + h, x:x + w] == label)
        out[y:y + h, x:x + w] |= piece
        parts, _, part_stats, _ = cv2.connectedComponentsWithStats(piece.astype(np.uint8), connectivity=8)
        sizes += part_stats[1:, cv2.CC_STAT_AREA].tolist()
    return out


def longest_path(skeleton: np.ndarray, ys: np.ndarray, xs: np.ndarray) -> np.ndarray:
    """The longest shortest path (the diameter, found by two Dijkstra sweeps; exact on a tree)
    through the skeleton pixels (``ys``, ``xs``) of one 8-connected component: (M, 2) (x, y)
    from one end to the other."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import dijkstra

    index = np.full(skeleton.shape, -1, np.int64)
    index[ys, xs] = np.arange(len(ys))
    rows, cols, lengths = [], [], []
    for dy, dx in ((0, 1), (1, 0), (1, 1), (1, -1)):
        y2, x2 = ys + dy, xs + dx
        inside = (y2 < skeleton.shape[0]) & (x2 >= 0) & (x2 < skeleton.shape[1])
        other = np.full(len(ys), -1, np.int64)
        other[inside] = index[y2[inside], x2[inside]]
        linked = other >= 0
        rows.append(np.flatnonzero(linked))
        cols.append(other[linked])
        lengths.append(np.full(int(linked.sum()), np.hypot(dy, dx)))
    graph = coo_matrix((np.concatenate(lengths), (np.concatenate(rows), np.concatenate(cols))), shape=(len(ys), len(ys))).tocsr()
    first = dijkstra(graph, directed=False, indices=0)
    start = int(np.argmax(np.where(np.isfinite(first), first, -1)))
    far, previous = dijkstra(graph, directed=False, indices=start, return_predecessors=True)
    node = int(np.argmax(np.where(np.isfinite(far), far, -1)))
    path = [node]
    while node != start:
        node = int(previous[node])
        path.append(node)
    return np.column_stack([xs[path], ys[path]])


def thread_path(skeleton: np.ndarray, components: int = 2) -> np.ndarray | None:
    """The longest line's path through a line map's ``skeleton`` (bool, half resolution): of its
    ``components`` largest components, the diameter (`longest_path`) that is longest, (M, 2) (x,
    y) from one end to the other in the skeleton's pixels; None where the skeleton is empty."""
    count, labels, stats, _ = cv2.connectedComponentsWithStats(skeleton.astype(np.uint8), connectivity=8)
    if count <= 1:
        return None
    best = None
    for label in np.argsort(-stats[1:, cv2.CC_STAT_AREA], kind="stable")[:components] + 1:
        ys, xs = np.nonzero(labels == label)
        path = longest_path(skeleton, ys, xs)
        length = float(np.hypot(*np.diff(path, axis=0).T).sum()) if len(path) > 1 else 0.0
        if best is None or length > best[0]:
            best = (length, path)
    return best[1]


def thread_path_points(gray: np.ndarray | None, *, step_px: float = 16.0, reach_px: float = 32.0, step_reach_px: float = 320.0,
                       components: int = 2, lines: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray:
    """(N, 2) float64 (x, y) in ``gray``'s pixels: points along both ends of the longest line's
    path (of the ``components`` largest skeleton components, the one whose diameter
    `longest_path` is longest): every ``step_px`` over the last ``reach_px``, and where the
    line's grey changes most within ``step_reach_px`` of each end. The thread is the image's
    longest curvilinear structure; where a clutter stroke touches its free end the path runs on
    along the stroke past the tip, and the tip is where the grey steps from the thread's to the
    stroke's. ``lines``: `line_skeleton` of ``gray`` with at least ``components`` longest lines,
    where the caller has it (``gray`` is then not used)."""
    small, skeleton = lines if lines is not None else line_skeleton(gray, longest=components)
    path = thread_path(skeleton, components)
    if path is None:
        return np.zeros((0, 2))
    along = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(path, axis=0).T))]) * SHRINK
    total = along[-1]
    darkest = cv2.erode(small, np.ones((3, 3), np.uint8))
    brightest = cv2.dilate(small, np.ones((3, 3), np.uint8))
    # the line's grey: its far side from the ground (a dark or a bright line)
    level = np.median(small)
    profile = np.where(level - darkest[path[:, 1], path[:, 0]] > brightest[path[:, 1], path[:, 0]] - level,
                       darkest[path[:, 1], path[:, 0]], brightest[path[:, 1], path[:, 0]])
    picks = []
    for s in np.arange(0.0, min(reach_px, total / 2) + 1e-9, step_px):
        for at in (s, total - s):
            picks.append(int(np.argmin(np.abs(along - at))))
    # the step of the line's grey at each path pixel: the mean over the window before it against
    # the mean over the window after it (``window`` px at full resolution each side)
    window = 12.0
    sums = np.concatenate([[0.0], np.cumsum(profile, dtype=np.float64)])
    at = np.arange(len(path))
    lo = np.searchsorted(along, along - window, side="left")
    hi = np.searchsorted(along, along + window, side="right")
    before, after = at - lo, hi - at - 1
    ok = (before > 0) & (after > 0)
    steps = np.zeros(len(path))
    steps[ok] = np.abs((sums[at[ok]] - sums[lo[ok]]) / before[ok] - (sums[hi[ok]] - sums[at[ok] + 1]) / after[ok])
    for dist in (along, total - along):
        near = np.flatnonzero(ok & (dist > window) & (dist <= min(step_reach_px, total / 2)))
        if len(near) and steps[near].max() > 0:
            picks.append(int(near[np.argmax(steps[near])]))
    points = path[np.unique(picks)].astype(np.float64)
    return (points + 0.5) * SHRINK - 0.5
