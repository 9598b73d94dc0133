"""Detours: where a traced pixel path leaves the thread sideways and comes back onto it.

Beside a blob, a fat patch or a highlight that touches the thread, the front spreads through the
blob as fast as along the thread (both are bright in the filter response), and where the thread's
own response dips there (its contrast drops next to the bright blob) the way down to the tip
(back propagation or steepest descent of the arrival map, eq. 11) swings into the blob and back.
The swing is a sharp corner on the path, so the part past it no longer counts as thread when ends
are weighed (`first_corner`): every end's way down breaks at the same blob, and the real end loses
to a stray one near the tip. A suture is stiff: it cannot leave its own line and rejoin it a few
tens of px on. So a stretch of path that is much longer than the straight chord between its ends,
where the chord runs on the thread's mask along the path's heading before and after it, is a
detour, and the chord replaces it.

A tight bend of the thread is no detour: its chord points away from the heading before and after
it. A loop of the thread crossing itself also comes back to its own line; it is left alone since
its arc is far longer than a detour's. (With the defaults, no stretch of the truth centrelines of
the 420 views of the six tuning seed sets of bench/tracers.py is a detour, even with the chord
allowed anywhere; with a 60 px chord, 59 are.)

Paths are (N, 2) int64 (x, y) pixels, 8-connected, ordered tip → end.
"""
from __future__ import annotations

import numpy as np

from suturekit.plugins.solvers import _fmm

from ._walk import join_pixels, line_runs


def find_detours(
    path: np.ndarray,
    on_thread: np.ndarray,
    *,
    max_chord_px: float = 45.0,
    max_arc_px: float = 90.0,
    min_chord_px: float = 4.0,
    min_ratio: float = 1.1,
    min_extra_px: float = 4.0,
    max_angle_deg: float = 30.0,
    heading_px: int = 8,
    native: bool = True,
) -> list[tuple[int, int]]:
    """The detours of a pixel path, as (i, j) index pairs, in order and not overlapping.

    A detour from point i to point j: the chord between them is ``min_chord_px`` to
    ``max_chord_px`` long, the path between them is at most ``max_arc_px`` long and at least
    ``min_ratio`` times the chord plus ``min_extra_px``, the chord points within
    ``max_angle_deg`` of the path's heading over the ``heading_px`` points before i and after j,
    and every pixel of the chord is on ``on_thread`` (bool map, e.g. the gap-bridged mask). From
    each i the longest such detour is taken, and the search goes on after its j. ``native``: the
    search in the solver's compiled extension (`_fmm.find_detours`, the same arithmetic in the
    same order: the same detours), else the numpy reference below.
    """
    path = np.asarray(path, dtype=np.int64).reshape(-1, 2)
    n = len(path)
    if n < 2 * heading_px + 3:
        return []
    cos_max = np.cos(np.radians(max_angle_deg))
    if native:
        mask = np.ascontiguousarray(on_thread, dtype=bool).view(np.uint8)
        found = _fmm.find_detours(np.ascontiguousarray(path), mask, float(max_chord_px), float(max_arc_px), float(min_chord_px),
                                  float(min_ratio), float(min_extra_px), float(cos_max), int(heading_px))
        return [(int(a), int(b)) for a, b in found]
    points = path.astype(np.float64)
    arc = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(points, axis=0).T))])
    reach = int(np.searchsorted(arc, max_arc_px)) + 1  # the most points a detour spans
    reach = min(reach, n - 1)
    i = np.arange(heading_px, n - heading_px)[:, None]
    j = i + np.arange(1, reach + 1)[None, :]
    inside = j < n - heading_px
    j = np.where(inside, j, i)
    chord = points[j] - points[i]
    length = np.hypot(chord[..., 0], chord[..., 1])
    span = arc[j] - arc[i]
    ok = inside & (length >= min_chord_px) & (length <= max_chord_px) & (span <= max_arc_px)
    ok &= span >= min_ratio * length + min_extra_px
    if not ok.any():
        return []
    # the heading and mask tests only for the pairs that passed the cheap ones
    rows, cols = np.nonzero(ok)
    starts, stops = i[rows, 0], j[rows, cols]
    chord, length = chord[rows, cols], length[rows, cols]
    unit = chord / np.maximum(length, 1e-12)[:, None]

    def aligned(heading: np.ndarray) -> np.ndarray:
        norm = np.maximum(np.hypot(heading[:, 0], heading[:, 1]), 1e-12)
        return (unit * heading).sum(-1) / norm >= cos_max

    keep = aligned(points[starts] - points[starts - heading_px]) & aligned(points[stops + heading_px] - points[stops])
    keep[keep] = _chords_on(path[starts[keep]], path[stops[keep]], on_thread)
    ok[:] = False
    ok[rows[keep], cols[keep]] = True
    detours: list[tuple[int, int]] = []
    next_free = 0
    for r in np.flatnonzero(ok.any(axis=1)):
        start = int(i[r, 0])
        if start < next_free:
            continue
        passing = np.flatnonzero(ok[r])
        if len(passing):  # the longest detour from here
            detours.append((start, int(j[r, passing[-1]])))
            next_free = detours[-1][1]
    return detours


def _chords_on(starts: np.ndarray, stops: np.ndarray, on_thread: np.ndarray, batch: int = 4096) -> np.ndarray:
    """For each chord starts[k] -> stops[k] ((K, 2) int pixels), whether every pixel of its
    straight 8-connected run (`line_runs`, as `join_pixels` draws it) is on ``on_thread``; in batches, all
    chords of a batch at once."""
    out = np.zeros(len(starts), dtype=bool)
    for lo in range(0, len(starts), batch):
        pixels, _ = line_runs(starts[lo : lo + batch], stops[lo : lo + batch])
        out[lo : lo + batch] = on_thread[pixels[..., 1], pixels[..., 0]].all(axis=1)
    return out


def cut_detours(path: np.ndarray, on_thread: np.ndarray, **options) -> np.ndarray:
    """The path with each detour (`find_detours`) replaced by the straight pixel run along its
    chord. Options are those of `find_detours`."""
    path = np.asarray(path, dtype=np.int64).reshape(-1, 2)
    detours = find_detours(path, on_thread, **options)
    if not detours:
        return path
    pieces, last = [], 0
    for start, stop in detours:
        pieces.append(path[last:start])
        pieces.append(join_pixels(np.array([path[start], path[stop]]))[:-1])
        last = stop
    pieces.append(path[last:])
    return np.concatenate(pieces)
