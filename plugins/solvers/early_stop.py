"""Where the solvers may stop marching: the part of the thread mask that holds the source.

The tracer only needs arrival times along the thread (Section IV-C), so marching can stop once
the mask's connected component that holds the tip (with a margin) is frozen; on a thread that
covers a small part of the image that is a small fraction of the full map's work.
"""

from __future__ import annotations

import cv2
import numpy as np
from suturekit.framework.imageops import disk, fill_component


def source_component(
    mask: np.ndarray | None,
    source: np.ndarray,
    *,
    dilation_px: int = 3,
    snap_radius_px: float = 10.0,
) -> np.ndarray | None:
    """The connected component (8-connected) of the dilated mask that holds the source.

    ``mask`` is dilated by a disc of radius ``dilation_px`` first, so that the component keeps a
    margin around the thread and bridges gaps narrower than about twice that. If the source
    (x, y), rounded to the nearest pixel, is off the dilated mask, the component of the dilated
    mask pixel nearest to it within ``snap_radius_px`` is taken. Returns None (no early stop)
    when the mask is None, empty, or has no pixel that close to the source.
    """
    if mask is None:
        return None
    region = np.asarray(mask)
    if region.ndim != 2:
        raise ValueError(f"mask must be 2-D, got shape {region.shape}")
    region = np.ascontiguousarray(region != 0, dtype=np.uint8)
    # Only the mask's bounding box grown by the dilation can hold the component: the dilation,
    # the search and the fill run on that window (the same pixels as over the whole image:
    # OpenCV's dilation takes the border as background, and outside the box there is none).
    bx, by, bw, bh = cv2.boundingRect(region)
    if bw == 0 or bh == 0:
        return None
    grow = max(int(dilation_px), 0)
    height, width = region.shape
    x0, y0 = max(bx - grow, 0), max(by - grow, 0)
    x1, y1 = min(bx + bw + grow, width), min(by + bh + grow, height)
    window = region[y0:y1, x0:x1]
    if dilation_px > 0:
        window = cv2.dilate(window, disk(dilation_px))
    seed = _nearest_on(window, np.asarray(source, dtype=np.float64).reshape(2) - (x0, y0), snap_radius_px)
    if seed is None:
        return None
    filled, _ = fill_component(np.ascontiguousarray(window), seed)  # visits only its component
    component = np.zeros(region.shape, dtype=bool)
    component[y0:y1, x0:x1] = filled[1:-1, 1:-1].view(bool)
    return component


def _nearest_on(region: np.ndarray, source: np.ndarray, radius: float) -> tuple[int, int] | None:
    """The pixel (x, y) of ``region`` nearest to ``source`` within ``radius``, or None."""
    height, width = region.shape
    sx, sy = (int(v) for v in np.floor(np.asarray(source, dtype=np.float64).reshape(2) + 0.5))
    if 0 <= sx < width and 0 <= sy < height and region[sy, sx]:
        return sx, sy
    reach = int(np.floor(radius))
    x0, x1 = max(sx - reach, 0), min(sx + reach + 1, width)
    y0, y1 = max(sy - reach, 0), min(sy + reach + 1, height)
    if x0 >= x1 or y0 >= y1:
        return None
    ys, xs = np.nonzero(region[y0:y1, x0:x1])
    if len(xs) == 0:
        return None
    xs, ys = xs + x0, ys + y0
    d2 = (xs - sx) ** 2 + (ys - sy) ** 2
    best = int(np.argmin(d2))  # the first nearest in row-major order: deterministic
    if d2[best] > radius * radius:
        return None
    return int(xs[best]), int(ys[best])
