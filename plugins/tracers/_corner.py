"""Corners along a traced path: where it stops being one smooth thread.

A suture is stiff on the scale of a few of its widths: along the real threads of the synthetic
scenes the centreline turns by at most ~40° between two successive 8 px chords (measured on both
benchmark seed sets, 112 views), while a way down that runs through a network of clutter (a
vessel pattern, a textured patch) or off the thread's end onto a line touching it turns by
60-150° there. (Measured on the smoothed path a turn reads a little less sharp than it is; the
45° threshold catches turns of about 60° and more.) So when candidate ends are weighed (`_ends`), a way down counts as thread only
up to its first such corner; and a corner within the last few tens of px of the traced
centreline is a hook onto something beside the end (a blob, a short crease), not the thread,
which runs straight into its entry hole. (A corner further from the end may be a tight bend of
the thread itself, a U whose legs lie a few widths apart, so it is left alone there.)

Polylines are (N, 2) float64 (x, y) pixels, ordered tip → end.
"""
from __future__ import annotations

import cv2
import numpy as np

from ._centerline import resample_polyline, smooth_polyline


def turn_angles(points: np.ndarray, chord: int) -> np.ndarray:
    """The turn (degrees) at each point of a polyline sampled every 1 px: the angle between the
    chord from ``chord`` samples back to it and the chord from it to ``chord`` samples ahead
    (NaN within ``chord`` of either end)."""
    points = np.asarray(points, dtype=np.float64)
    n = len(points)
    out = np.full(n, np.nan)
    if chord < 1 or n < 2 * chord + 1:
        return out
    behind = points[chord : n - chord] - points[: n - 2 * chord]
    ahead = points[2 * chord :] - points[chord : n - chord]
    norm = np.hypot(*behind.T) * np.hypot(*ahead.T)
    cos = np.einsum("ij,ij->i", behind, ahead) / np.maximum(norm, 1e-12)
    out[chord : n - chord] = np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))
    return out


def first_corner(
    path: np.ndarray, *, max_turn_deg: float = 45.0, chord_px: int = 8, smoothing_px: float = 2.0,
    after_px: float = 0.0,
) -> float | None:
    """The arc length (px from the start) of the path's first corner, or None.

    The path is resampled every 1 px and smoothed (σ = ``smoothing_px``); a corner is a run of
    points turning by more than ``max_turn_deg`` between chords of ``chord_px`` (`turn_angles`),
    placed at the run's sharpest point. Only corners at least ``after_px`` along count.
    ``max_turn_deg`` 180 finds none.
    """
    if max_turn_deg >= 180:
        return None
    points = resample_polyline(np.asarray(path, dtype=np.float64), 1.0)
    if len(points) < 2 * chord_px + 1:
        return None
    angle = turn_angles(smooth_polyline(points, smoothing_px), chord_px)
    angle[: max(int(np.ceil(after_px)), 0)] = np.nan
    sharp = np.nan_to_num(angle, nan=0.0) > max_turn_deg
    if not sharp.any():
        return None
    start = int(np.argmax(sharp))
    stop = start + int(np.argmin(sharp[start:])) if not sharp[start:].all() else len(sharp)
    return float(start + int(np.argmax(angle[start:stop])))  # the samples lie 1 px apart


def branches_around(
    region: np.ndarray, center: np.ndarray, radius: float, *, exclude: np.ndarray | None = None, samples: int = 96
) -> int:
    """How many separate runs of ``region`` pixels (bool map) the circle of ``radius`` px round
    ``center`` (x, y) crosses: 2 along a lone thread, 3 or more where other lines join it. With
    ``exclude`` (bool map), runs that touch it do not count (the traced path's own crossings)."""
    angles = np.linspace(0.0, 2 * np.pi, samples, endpoint=False)
    x = np.floor(center[0] + radius * np.cos(angles) + 0.5).astype(np.int64)
    y = np.floor(center[1] + radius * np.sin(angles) + 0.5).astype(np.int64)
    h, w = region.shape
    inside = (x >= 0) & (x < w) & (y >= 0) & (y < h)
    on = np.zeros(samples, dtype=bool)
    on[inside] = region[y[inside], x[inside]]
    if on.all():
        return 1
    starts = np.flatnonzero(on & ~np.roll(on, 1))
    if exclude is None:
        return len(starts)
    hit = np.zeros(samples, dtype=bool)
    hit[inside] = exclude[y[inside], x[inside]]
    count = 0
    for first in starts:
        run = (first + np.arange(samples)) % samples
        run = run[: int(np.argmin(on[run])) or samples]
        count += not hit[run].any()
    return count


def junction_corner(
    centerline: np.ndarray, region: np.ndarray, *, max_turn_deg: float = 50.0, chord_px: int = 12,
    radius_px: float = 10.0, after_px: float = 20.0, smoothing_px: float = 2.0, clear_px: int = 3,
) -> float | None:
    """The arc length (px from the start) of the centreline's first point turning by more than
    ``max_turn_deg`` between chords of ``chord_px`` (`turn_angles`) where another line joins the
    thread's ``region``: the circle of ``radius_px`` round it crosses a run of ``region`` that
    the centreline itself (``clear_px`` either side) does not pass through (`branches_around`;
    the legs of a tight U are the thread itself; ``region`` is best the thread's mask pixels, not
    a dilated mask, whose rim round a tight bend lies farther from the centreline). At least ``after_px`` along; None if there is
    none. (Cutting there, where the turn gets sharp, left less of the crease than cutting at the
    turn's sharpest point: 395 and 382 against 393 and 380 successes of 420, front-back and
    geodesic, on the tuning seeds.) A suture does not turn that sharply where it crosses or
    touches a line (on the truth centrelines of the six tuning seed sets of bench/tracers.py
    the turn there is at most 43°); a path that turns off onto the line has left the thread."""
    if max_turn_deg >= 180:
        return None
    points = smooth_polyline(resample_polyline(np.asarray(centerline, dtype=np.float64), 1.0), smoothing_px)
    angle = turn_angles(points, chord_px)
    angle[: max(int(np.ceil(after_px)), 0)] = np.nan
    sharp = np.flatnonzero(np.nan_to_num(angle, nan=0.0) > max_turn_deg)
    if len(sharp) == 0:
        return None
    own = np.zeros(region.shape, dtype=np.uint8)
    cv2.polylines(own, [np.round(points).astype(np.int32).reshape(-1, 1, 2)], False, 1, thickness=2 * clear_px + 1)
    own = own.astype(bool)
    for k in sharp:
        if branches_around(region, points[k], radius_px, exclude=own) >= 1:
            return float(k)  # where the turn gets sharp, a few px before its sharpest point
    return None
