"""A traced centreline moved across the thread to the middle of its silhouette in the image.

`refine_centerline` puts the centreline on the ridge of the filter's response. The response
peaks on the thread's axis only where the thread looks the same on both sides of it; a thread
lit from one side has one rim dark and the other pale, a thick thread with a specular stripe
off its axis has one dark band wider than the other, and the ridge sits on the darker side, up
to half the thread's width off its axis (2-3 px on the thick threads of the synthetic rigs,
consistently on one side). That offset is the same in both views, so it survives the matching:
the 2D centreline is off by it, and on a thread that bends the 3D curve is longer or shorter by
about the offset times the angle turned.

The silhouette is where the thread's colour departs from the ground's. Across the thread at
each centreline point the image is read along the normal; each side's ground colour is the
median of the samples ``ground_px`` out on that side; from each side's far end inwards, the
first sample whose colour lies at least ``level`` of the way to the farthest one from that
ground (within ``inner_px`` of the centreline) is that side's edge, interpolated between samples.
The middle of the two edges, smoothed along the thread (a running median, then a Gaussian: the
offset is a property of the thread's lighting, not of single profiles), is where the point
moves. A profile whose middle lies more than ``max_offset_px`` off, or whose edges lie less than
1 px apart, gives no offset and takes its neighbours'; a thread where fewer than ``min_share`` of
the profiles give one is left where it is.
"""
from __future__ import annotations

import numpy as np
from scipy.ndimage import gaussian_filter1d, median_filter
from suturekit.framework.imageops import sample_cubic_window, to_float

from ._centerline import _arc_length, smooth_polyline, unit_normals


def silhouette_offsets(
    image: np.ndarray,
    centerline: np.ndarray,
    *,
    reach_px: float = 11.0,
    ground_px: tuple[float, float] = (7.0, 11.0),
    inner_px: float = 5.0,
    level: float = 0.5,
    step: float = 0.5,
    max_offset_px: float = 4.0,
    min_share: float = 0.5,
    window: int = 21,
    sigma: float = 3.0,
    every: int = 2,
) -> tuple[np.ndarray, np.ndarray]:
    """Per point of ``centerline`` (N, 2; x, y in ``image``'s pixels) the offset (px, along the
    returned unit normals (N, 2)) from it to the middle of the thread's silhouette; zeros where
    the silhouette cannot be read (see the module docstring). ``window`` and ``sigma`` are in
    points; the profiles are read at every ``every``-th point (and the last), the smoothed offset
    interpolated between them."""
    points = np.asarray(centerline, dtype=np.float64).reshape(-1, 2)
    normals = unit_normals(smooth_polyline(points, 2.0))
    zeros = np.zeros(len(points))
    if len(points) < 3:
        return zeros, normals
    every = max(int(every), 1)
    read = np.unique(np.r_[np.arange(0, len(points), every), len(points) - 1])
    side = int(np.ceil(reach_px / step))
    grid = np.arange(-side, side + 1) * step
    where = points[read, None, :] + grid[None, :, None] * normals[read, None, :]
    profile = sample_cubic_window(image, where, convert=to_float)  # (points read, offsets, channels) float32
    far = (np.abs(grid) >= ground_px[0]) & (np.abs(grid) <= ground_px[1])
    grounds = (np.median(profile[:, far & (grid < 0)], axis=1), np.median(profile[:, far & (grid > 0)], axis=1))
    inner = np.abs(grid) <= inner_px
    edges = []
    for ground, inwards in zip(grounds, (1, -1)):
        away = np.sqrt(np.square(profile - ground[:, None, :].astype(np.float32)).sum(axis=2))[:, ::inwards]  # from the far end in
        bar = level * away[:, inner[::inwards]].max(axis=1)
        over = away >= bar[:, None]
        first = np.argmax(over, axis=1)
        ok = over.any(axis=1) & (first > 0) & (bar > 0)
        rows = np.arange(len(read))
        before, at = away[rows, np.maximum(first - 1, 0)], away[rows, first]
        frac = np.clip((bar - before) / np.maximum(at - before, 1e-12), 0.0, 1.0)
        position = grid[::inwards][np.maximum(first - 1, 0)] + inwards * step * frac
        edges.append((position, ok))
    (low, ok_low), (high, ok_high) = edges
    middle = 0.5 * (low + high)
    valid = ok_low & ok_high & (high - low > 1.0) & (np.abs(middle) <= max_offset_px)
    if valid.mean() < min_share:
        return zeros, normals
    middle = np.interp(read, read[valid], middle[valid])
    size = max(1, min(int(round(window / every)) | 1, len(read)))
    smooth = gaussian_filter1d(median_filter(middle, size=size, mode="nearest"), sigma / every, mode="nearest")
    return np.interp(np.arange(len(points)), read, smooth), normals


def centre_on_silhouette(image: np.ndarray, centerline: np.ndarray, *, anchor_px: float = 0.0, **kwargs) -> np.ndarray:
    """``centerline`` moved across the thread to the middle of its silhouette (`silhouette_offsets`).
    With ``anchor_px`` > 0 the first point stays where it is (a tip placed by the detector or the
    user) and the offset grows linearly to its full value over that arc length."""
    points = np.asarray(centerline, dtype=np.float64).reshape(-1, 2)
    offsets, normals = silhouette_offsets(image, points, **kwargs)
    if anchor_px > 0:
        offsets = offsets * np.clip(_arc_length(points) / anchor_px, 0.0, 1.0)
    return points + offsets[:, None] * normals
