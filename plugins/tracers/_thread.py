"""The thread in the filter's mask: the tip's component, the end candidates, path checks.

Failures here are `ReconstructionError` with a one-line reason; the plugins add stage and view.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from suturekit.framework.errors import ReconstructionError
from suturekit.framework.imageops import disk, fill_component


@dataclass(frozen=True)
class ThreadComponent:
    """The part of the mask that holds the tip's thread.

    ``pixels``: the mask pixels of the component (bool HxW). ``region``: the same component in the
    gap-bridged (dilated) mask, a little wider than the thread; walks that stay in it stay on the
    thread. ``anchor``: the mask pixel (x, y) nearest to the tip.
    """

    pixels: np.ndarray
    region: np.ndarray
    anchor: tuple[int, int]


def thread_component(
    mask: np.ndarray, tip: tuple[int, int], *, snap_px: int = 6, bridge_px: int = 2
) -> ThreadComponent:
    """The 8-connected component of the mask that holds the tip.

    The mask is first dilated by ``bridge_px`` so short gaps along the thread (a highlight, a
    faint stretch) do not split it. The tip need not lie on the mask (a detected tip sits at the
    very end, where the response fades): the nearest mask pixel within ``snap_px`` anchors the
    component. No mask pixel that close: the tip is on background.
    """
    mask = np.asarray(mask, dtype=bool)
    h, w = mask.shape
    x, y = tip
    x0, x1, y0, y1 = max(x - snap_px, 0), min(x + snap_px + 1, w), max(y - snap_px, 0), min(y + snap_px + 1, h)
    window = mask[y0:y1, x0:x1]
    if not window.any():
        raise ReconstructionError(
            f"the tip ({x}, {y}) is on background: no thread pixel within {snap_px} px"
        )
    wy, wx = np.nonzero(window)
    d2 = (wx + x0 - x) ** 2 + (wy + y0 - y) ** 2
    nearest = int(np.argmin(d2))
    if d2[nearest] > snap_px**2:
        raise ReconstructionError(
            f"the tip ({x}, {y}) is on background: no thread pixel within {snap_px} px"
        )
    anchor = (int(wx[nearest] + x0), int(wy[nearest] + y0))
    as_u8 = mask.astype(np.uint8)
    bridged = cv2.dilate(as_u8, disk(bridge_px)) if bridge_px > 0 else as_u8
    filled, _ = fill_component(np.ascontiguousarray(bridged), anchor)  # the anchor is on the mask, so on `bridged`
    region = np.ascontiguousarray(filled[1:-1, 1:-1].view(bool))
    return ThreadComponent(pixels=region & mask, region=region, anchor=anchor)


def farthest_pixel(time: np.ndarray, candidates: np.ndarray) -> tuple[int, int] | None:
    """The candidate pixel (x, y) with the largest finite arrival time, or None."""
    ys, xs = np.nonzero(candidates)
    if len(ys) == 0:
        return None
    values = np.asarray(time[ys, xs], dtype=np.float64)
    values[~np.isfinite(values)] = -np.inf
    best = int(np.argmax(values))
    if not np.isfinite(values[best]):
        return None
    return int(xs[best]), int(ys[best])


def end_in_roi(
    time: np.ndarray, candidates: np.ndarray, center: tuple[int, int], roi_size: int
) -> tuple[int, int] | None:
    """The refined end p_e: within the square RoI of side ``roi_size`` centred on the turning
    point, the candidate pixel with the largest finite arrival time (None if the RoI holds none).
    """
    h, w = time.shape
    half = roi_size // 2
    x, y = center
    x0, x1, y0, y1 = max(x - half, 0), min(x + half + 1, w), max(y - half, 0), min(y + half + 1, h)
    found = farthest_pixel(time[y0:y1, x0:x1], candidates[y0:y1, x0:x1])
    if found is None:
        return None
    return found[0] + x0, found[1] + y0


def off_thread_fraction(path: np.ndarray, mask: np.ndarray, margin: int = 2) -> float:
    """The fraction of the path's pixels farther than ``margin`` px (a disk) from every mask pixel."""
    path = np.asarray(path, dtype=np.int64)
    if len(path) == 0:
        return 1.0
    h, w = mask.shape
    x0, y0 = max(int(path[:, 0].min()) - margin, 0), max(int(path[:, 1].min()) - margin, 0)
    x1, y1 = min(int(path[:, 0].max()) + margin + 1, w), min(int(path[:, 1].max()) + margin + 1, h)
    crop = np.asarray(mask[y0:y1, x0:x1], dtype=np.uint8)
    if margin > 0:
        crop = cv2.dilate(crop, disk(margin))
    return float(1.0 - crop[path[:, 1] - y0, path[:, 0] - x0].astype(bool).mean())


def local_halfwidth(pixels: np.ndarray, center: tuple[int, int], radius: int = 12) -> float:
    """The thread's half-width (px) near ``center``: the largest distance from a thread pixel
    to the background within ``radius`` px (the mask's distance transform)."""
    h, w = pixels.shape
    x, y = center
    pad = radius + 16
    x0, x1, y0, y1 = max(x - pad, 0), min(x + pad + 1, w), max(y - pad, 0), min(y + pad + 1, h)
    crop = np.zeros((y1 - y0 + 2, x1 - x0 + 2), np.uint8)  # a background frame all round
    crop[1:-1, 1:-1] = pixels[y0:y1, x0:x1]
    dist = cv2.distanceTransform(crop, cv2.DIST_L2, 5)[1:-1, 1:-1]
    ix0, iy0 = max(x - radius, 0) - x0, max(y - radius, 0) - y0
    inner = dist[iy0 : iy0 + 2 * radius + 1, ix0 : ix0 + 2 * radius + 1]
    return float(inner.max()) if inner.size else 0.0
