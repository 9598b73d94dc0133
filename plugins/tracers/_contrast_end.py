"""The thread's far end read from the image's own contrast along its axis (`contrast_end`), and a
centreline moved to a blend of that end and its own (`blend_end`).

`locate_end` places the end where the filter's response falls, then a fixed number of the
response's half-widths back: the response is blurred by the filter's largest scale, and what
lies past a real end (a dark puncture, the cap, a shadow) prolongs it by an amount that varies
from thread to thread. The image itself is sharper. Along the centreline, and straight on past
its end, the thread's colour against the background beside it (the colour direction from the
background to the thread, measured over a stretch before the end) is read across the thread at
each step; its peak on the axis, over the local background a little farther out, stays at the
thread's level up to the end and falls to the background's past it. The end lies where that
peak falls below ``level`` of its level before the end, ``inset`` half-widths of the thread in
the image (the run of the profile across it at half contrast) plus ``offset_px`` back: a thread
entering the tissue narrows and darkens over about its own width past the entry point, a dark
puncture round the entry prolongs a dark thread's contrast, a free end's cap is rounded. The two
ends err differently (the response's end with the blur and the puncture, the image's with
texture and light), so the tracers blend them (`blend_end`).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.ndimage import gaussian_filter1d
from suturekit.framework.imageops import sample_cubic_window

from ._centerline import _arc_length, cut_at_arc, resample_polyline

_OFFSETS_PX = np.arange(-12.0, 12.0 + 1e-9, 0.5)  # across the thread
_SIDE_BAND_PX = (7.0, 11.0)  # where the background's colour is read over the reference stretch


def _axis(line: np.ndarray, start: float, stop: float, step: float) -> tuple[np.ndarray, np.ndarray]:
    """Arc positions from ``start`` to ``stop`` (past the end: straight on along the last 5 px's
    direction) and their points."""
    s = _arc_length(line)
    length = s[-1]
    back = line[-1] - line[int(np.searchsorted(s, max(length - 5.0, 0.0)))]
    norm = float(np.hypot(*back))
    tangent = back / norm if norm > 0 else np.array([1.0, 0.0])
    axis_s = np.arange(start, stop + step / 2, step)
    inside = axis_s <= length
    points = np.empty((len(axis_s), 2))
    points[inside, 0] = np.interp(axis_s[inside], s, line[:, 0])
    points[inside, 1] = np.interp(axis_s[inside], s, line[:, 1])
    points[~inside] = line[-1] + (axis_s[~inside] - length)[:, None] * tangent
    return axis_s, points


@dataclass(frozen=True)
class EndProfile:
    """The image's contrast along a centreline's last stretch and straight on past its end
    (`end_profile`): ``arc`` (px from the centreline's start; its length is ``length``), the
    thread's peak contrast over the local background there as a fraction of its median over the
    reference stretch (``relative``), the thread's half-width in the image (px) and its colour
    contrast against the background over the reference stretch (``contrast``, image units)."""

    arc: np.ndarray
    relative: np.ndarray
    length: float
    halfwidth: float
    contrast: float


def end_profile(
    centerline: np.ndarray,
    image: np.ndarray,
    *,
    extend_px: float = 25.0,
    reference_px: tuple[float, float] = (40.0, 10.0),
    step: float = 0.5,
) -> EndProfile | None:
    """The contrast profile `contrast_end` reads (see `EndProfile`), or None where it cannot be
    read: a line shorter than the reference stretch or no colour difference between the thread
    and its background there. The thread's and the background's colours are the medians on the
    axis and 7-11 px to either side over the stretch from ``reference_px[0]`` to
    ``reference_px[1]`` before the end; ``image`` is HxW or HxWxC, in the centreline's pixels."""
    line = np.asarray(centerline, dtype=np.float64).reshape(-1, 2)
    if len(line) < 3:
        return None
    length = float(_arc_length(line)[-1])
    far, near = reference_px
    if length < far:
        return None
    axis_s, points = _axis(line, max(length - far - 20.0, 0.0), length + extend_px, step)
    direction = np.gradient(gaussian_filter1d(points, 4.0, axis=0, mode="nearest"), axis=0)
    direction /= np.maximum(np.linalg.norm(direction, axis=1, keepdims=True), 1e-12)
    normals = np.column_stack([-direction[:, 1], direction[:, 0]])
    where = points[:, None, :] + _OFFSETS_PX[None, :, None] * normals[:, None, :]
    samples = sample_cubic_window(image, where).astype(np.float64)  # (points, offsets, channels)
    ref = (axis_s >= length - far) & (axis_s <= length - near)
    if ref.sum() < 5:
        return None
    on_axis = np.abs(_OFFSETS_PX) <= 0.5
    side = (np.abs(_OFFSETS_PX) >= _SIDE_BAND_PX[0]) & (np.abs(_OFFSETS_PX) <= _SIDE_BAND_PX[1])
    thread = np.median(samples[ref][:, on_axis].reshape(-1, samples.shape[2]), axis=0)
    background = np.median(samples[ref][:, side].reshape(-1, samples.shape[2]), axis=0)
    difference = thread - background
    energy = float(difference @ difference)
    if energy < 1e-12 * max(float(np.max(np.abs(samples))), 1.0) ** 2:  # no difference at the image's scale
        return None
    contrast = ((samples - background) @ difference) / energy  # 1 on the thread, 0 on the background
    # the thread's half-width: the run through the axis of the median profile at half contrast
    profile = np.median(contrast[ref], axis=0)
    centre = int(np.argmin(np.abs(_OFFSETS_PX)))
    lo = hi = centre
    while lo > 0 and profile[lo - 1] >= 0.5:
        lo -= 1
    while hi < len(profile) - 1 and profile[hi + 1] >= 0.5:
        hi += 1
    halfwidth = (hi - lo + 1) * 0.5 * (_OFFSETS_PX[1] - _OFFSETS_PX[0])
    band = (np.abs(_OFFSETS_PX) >= halfwidth + 3.5) & (np.abs(_OFFSETS_PX) <= halfwidth + 6.5)
    if not band.any():
        return None
    local = np.median(contrast[:, band], axis=1)
    peak = (contrast[:, np.abs(_OFFSETS_PX) <= 1.0] - local[:, None]).max(axis=1)
    typical = float(np.median(peak[ref]))
    if typical <= 0:
        return None
    return EndProfile(arc=axis_s, relative=peak / typical, length=length, halfwidth=float(halfwidth),
                      contrast=float(np.sqrt(energy)))


def contrast_end(
    centerline: np.ndarray,
    image: np.ndarray,
    *,
    level: float = 0.5,
    inset: float = 2.7,
    offset_px: float = 0.4,
    search_px: float = 15.0,
    hold_px: float = 2.0,
    **profile_kwargs,
) -> float | None:
    """The arc position (px from the centreline's first point; past its length, straight on along
    the end's direction) where the thread ends by the image's contrast (see the module): where
    `end_profile`'s relative contrast (``profile_kwargs`` passed on) falls below ``level`` and
    stays below for ``hold_px``, from ``search_px`` before the end on, less ``inset`` half-widths
    and ``offset_px``. None where the profile cannot be read or does not fall within it."""
    profile = end_profile(centerline, image, **profile_kwargs)
    if profile is None:
        return None
    arc, relative = profile.arc, profile.relative
    step = float(arc[1] - arc[0]) if len(arc) > 1 else 0.5
    hold = max(int(round(hold_px / step)), 1) + 1
    first = max(int(np.searchsorted(arc, profile.length - search_px)), 1)
    for k in range(first, len(relative) - hold + 1):
        if (relative[k : k + hold] < level).all():
            v0, v1 = relative[k - 1], relative[k]
            crossing = arc[k - 1] + ((v0 - level) / (v0 - v1) if v0 != v1 else 0.0) * step
            return float(crossing - (inset * profile.halfwidth + offset_px))
    return None


def move_end(centerline: np.ndarray, arc: float) -> np.ndarray:
    """The centreline cut at arc position ``arc`` or extended straight on along its end's
    direction to it."""
    line = np.asarray(centerline, dtype=np.float64).reshape(-1, 2)
    s = _arc_length(line)
    if arc >= s[-1]:
        if arc - s[-1] < 1e-9:
            return line.copy()
        _, points = _axis(line, arc, arc, 1.0)
        return np.vstack([line, points[-1:]])
    return cut_at_arc(line, arc)


def blend_end(
    centerline: np.ndarray, image: np.ndarray, *, weight: float, max_shift_px: float = 20.0,
    spacing: float | None = 1.0, **kwargs,
) -> np.ndarray | None:
    """The centreline with its end moved ``weight`` of the way to `contrast_end` (``kwargs``
    passed on), resampled at ``spacing`` (None: as `move_end` leaves it); None where the contrast
    end cannot be read or lies more than ``max_shift_px`` from the centreline's end (two
    different things were measured)."""
    line = np.asarray(centerline, dtype=np.float64).reshape(-1, 2)
    end = contrast_end(line, image, **kwargs)
    if end is None:
        return None
    length = float(_arc_length(line)[-1])
    if abs(end - length) > max_shift_px:
        return None
    arc = length + weight * (end - length)
    if arc <= 1.0:
        return None
    moved = move_end(line, arc)
    return moved if spacing is None else resample_polyline(moved, spacing)
