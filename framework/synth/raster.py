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


_LATTICE_STEP = 0.7  # < 1/sqrt(2): a lattice this fine puts a point in every pixel it crosses


def _candidate_pixels(distorted: np.ndarray, seg_reach: np.ndarray, width: int, height: int):
    """Pixels that may lie within reach of each segment: a lattice over the segment's strip
    (its length plus a pixel at both ends, times twice its reach, in distorted pixels) rounded
    to pixels, and a square about each end of the polyline for the round caps."""
    start, stop = distorted[:-1], distorted[1:]
    direction = stop - start
    length = np.linalg.norm(direction, axis=1)
    direction = direction / np.maximum(length, 1e-9)[:, None]
    normal = np.stack([-direction[:, 1], direction[:, 0]], axis=1)
    half = seg_reach * _DISTORTION_SLACK + 0.75
    n_along = int(np.ceil((length.max() + 2.0) / _LATTICE_STEP)) + 1
    n_across = int(np.ceil(2.0 * half.max() / _LATTICE_STEP)) + 1
    along = np.linspace(0.0, 1.0, n_along)[None, :, None] * (length + 2.0)[:, None, None] - 1.0  # (S, A, 1)
    across = np.linspace(-1.0, 1.0, n_across)[None, None, :] * half[:, None, None]  # (S, 1, B)
    xs = start[:, 0, None, None] + along * direction[:, 0, None, None] + across * normal[:, 0, None, None]
    ys = start[:, 1, None, None] + along * direction[:, 1, None, None] + across * normal[:, 1, None, None]
    seg = np.broadcast_to(np.arange(len(start))[:, None, None], xs.shape)
    xs, ys, seg = np.rint(xs).astype(np.int64).ravel(), np.rint(ys).astype(np.int64).ravel(), seg.ravel()
    caps_x, caps_y, caps_seg = [], [], []
    for vertex, segment in ((distorted[0], 0), (distorted[-1], len(start) - 1)):
        r = int(np.ceil(half[segment])) + 1
        gy, gx = np.mgrid[-r: r + 1, -r: r + 1]
        caps_x.append(round(vertex[0]) + gx.ravel())
        caps_y.append(round(vertex[1]) + gy.ravel())
        caps_seg.append(np.full(gx.size, segment))
    xs = np.concatenate([xs, *caps_x])
    ys = np.concatenate([ys, *caps_y])
    seg = np.concatenate([seg, *caps_seg])
    inside = (xs >= 0) & (xs < width) & (ys >= 0) & (ys < height)
    return xs[inside], ys[inside], seg[inside]


def polyline_band(distorted: np.ndarray, ideal: np.ndarray, reach: np.ndarray, ideal_map: np.ndarray) -> Band:
    """The band of pixels within ``reach`` (per vertex, ideal px) of the polyline.

    ``distorted``/``ideal``: (N, 2) the polyline's vertices in the distorted and ideal image;
    ``ideal_map``: (H, W, 2) the ideal position of every pixel. Each segment proposes the
    pixels of a strip about it (`_candidate_pixels`); each pixel keeps its nearest segment.
    """
    height, width = ideal_map.shape[:2]
    empty = Band(np.zeros(0, np.int64), np.zeros(0, np.float32), np.zeros(0, np.int64), np.zeros(0, np.float32))
    if len(distorted) < 2:
        return empty
    seg_reach = np.maximum(reach[:-1], reach[1:]).astype(np.float32)
    xs, ys, seg = _candidate_pixels(np.asarray(distorted, np.float64), seg_reach, width, height)
    if xs.size == 0:
        return empty
    a = ideal[:-1].astype(np.float32)
    b = ideal[1:].astype(np.float32)
    q = ideal_map[ys, xs]
    pa = a[seg]
    d = b[seg] - pa
    rel = q - pa
    dx, dy, rx, ry = d[:, 0], d[:, 1], rel[:, 0], rel[:, 1]
    length_sq = np.maximum(dx * dx + dy * dy, np.float32(1e-12))
    t = np.clip((rx * dx + ry * dy) / length_sq, 0.0, 1.0).astype(np.float32)
    ex = rx - t * dx
    ey = ry - t * dy
    dist = np.sqrt(ex * ex + ey * ey)
    keep = np.flatnonzero(dist <= seg_reach[seg])
    index = (ys * width + xs)[keep]
    dist, seg, t = dist[keep], seg[keep], t[keep]
    side = np.where(dx[keep] * ry[keep] - dy[keep] * rx[keep] < 0, np.float32(-1.0), np.float32(1.0))
    # a pixel proposed several times keeps the nearest segment (ties: the later segment)
    best = np.full(height * width, np.inf, np.float32)
    np.minimum.at(best, index, dist)
    win = np.flatnonzero(dist == best[index])
    last = np.full(height * width, -1, np.int64)
    np.maximum.at(last, index[win], seg[win])
    chosen = win[seg[win] == last[index[win]]]
    # the lattice hits most pixels more than once from the same segment: keep one
    _, first = np.unique(index[chosen], return_index=True)
    chosen = chosen[first]
    return Band(index=index[chosen], signed_distance=(dist * side)[chosen].astype(np.float32),
                segment=seg[chosen].astype(np.int64), t=t[chosen])
