"""Exact distances from pixels to a projected polyline, in a band around it (vectorised).

The distorted image is rendered by evaluating, at each pixel, the ideal (undistorted) pinhole
image at that pixel's undistorted position - the same as remapping an ideal image through the
inverse distortion map, without its resampling blur. So distances are measured in ideal pixels
from each pixel's ideal position to the ideal projection of the polyline; the band (which pixels
to look at) is found around the distorted projection.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

_DISTORTION_SLACK = 1.15  # ideal vs distorted pixel scale differs by a few percent at most


@dataclass(frozen=True)
class Band:
    """Pixels within reach of a polyline: flat index, signed distance to the nearest segment
    (ideal px, positive to the left of the direction of travel in image coordinates, i.e.
    along ``(-dy, dx)``), that segment's index and the parameter ``t`` in [0, 1] along it."""

    index: np.ndarray  # (P,) int64, unique, into the flattened H x W image
    signed_distance: np.ndarray  # (P,) float32
    segment: np.ndarray  # (P,) int64
    t: np.ndarray  # (P,) float32

    def __len__(self) -> int:
        return int(self.index.size)


def decimate(pixels: np.ndarray, max_step_px: float) -> np.ndarray:
    """Indices of a subset of an ordered polyline's vertices, consecutive ones at most
    ``max_step_px`` apart where the input allows; both ends kept."""
    step = np.linalg.norm(np.diff(pixels, axis=0), axis=1)
    arc = np.concatenate([[0.0], np.cumsum(step)])
    bins = np.floor(arc / max(max_step_px, 1e-6)).astype(np.int64)
    keep = np.concatenate([[True], bins[1:] != bins[:-1]])
    keep[-1] = True
    return np.nonzero(keep)[0]


def polyline_band(distorted: np.ndarray, ideal: np.ndarray, reach: np.ndarray, ideal_map: np.ndarray) -> Band:
    """The band of pixels within ``reach`` (per vertex, ideal px) of the polyline.

    ``distorted``/``ideal``: (N, 2) the polyline's vertices in the distorted and ideal image;
    ``ideal_map``: (H, W, 2) the ideal position of every pixel. Each segment looks at a square
    window around its distorted midpoint wide enough for its reach; a pixel seen by several
    segments keeps the nearest.
    """
    height, width = ideal_map.shape[:2]
    a = ideal[:-1].astype(np.float32)
    b = ideal[1:].astype(np.float32)
    mid = 0.5 * (distorted[:-1] + distorted[1:])
    half_length = 0.5 * np.linalg.norm(distorted[1:] - distorted[:-1], axis=1)
    seg_reach = np.maximum(reach[:-1], reach[1:]).astype(np.float32)
    half = int(np.ceil((half_length + seg_reach * _DISTORTION_SLACK).max())) + 1
    offsets = np.arange(-half, half + 1)
    on_image = (mid[:, 0] > -half) & (mid[:, 0] < width + half) & (mid[:, 1] > -half) & (mid[:, 1] < height + half)
    segments = np.nonzero(on_image)[0]
    if segments.size == 0:
        empty = np.zeros(0, np.int64)
        return Band(empty, np.zeros(0, np.float32), empty, np.zeros(0, np.float32))
    cx = np.rint(mid[segments, 0]).astype(np.int64)
    cy = np.rint(mid[segments, 1]).astype(np.int64)
    xs = (cx[:, None, None] + offsets[None, None, :]).repeat(offsets.size, axis=1)
    ys = (cy[:, None, None] + offsets[None, :, None]).repeat(offsets.size, axis=2)
    seg = np.broadcast_to(segments[:, None, None], xs.shape)
    inside = (xs >= 0) & (xs < width) & (ys >= 0) & (ys < height)
    xs, ys, seg = xs[inside], ys[inside], seg[inside]
    q = ideal_map[ys, xs]
    pa = a[seg]
    d = b[seg] - pa
    rel = q - pa
    length_sq = np.maximum((d * d).sum(axis=1), np.float32(1e-12))
    t = np.clip((rel * d).sum(axis=1) / length_sq, 0.0, 1.0).astype(np.float32)
    nearest = pa + t[:, None] * d
    dist = np.sqrt(((q - nearest) ** 2).sum(axis=1))
    keep = dist <= seg_reach[seg]
    index = (ys * width + xs)[keep]
    dist, seg, t = dist[keep], seg[keep], t[keep]
    side = np.sign(d[keep, 0] * rel[keep, 1] - d[keep, 1] * rel[keep, 0])
    side[side == 0] = 1.0
    # a pixel seen by several segments keeps the nearest (ties: the later segment)
    best = np.full(height * width, np.inf, np.float32)
    np.minimum.at(best, index, dist)
    win = np.nonzero(dist == best[index])[0]
    last = np.full(height * width, -1, np.int64)
    np.maximum.at(last, index[win], seg[win])
    chosen = win[seg[win] == last[index[win]]]
    return Band(index=index[chosen], signed_distance=(dist * side)[chosen].astype(np.float32),
                segment=seg[chosen].astype(np.int64), t=t[chosen])
