"""The paper's matcher: key points paired by equal rectified rows (Section IV-C, Fig. 7).

N key points are taken along the left centreline, one every ``K/N`` samples from the tip (the
tip and the end included), and each is paired with the right centreline SAMPLE on the same
rectified row: the nearest sample by row, without interpolation, as the paper does. Where a row
meets the right centreline several times (each crossing is a local minimum of the row distance),
the first crossing after the previous key point's match is taken, which keeps the order along
the thread; if none lies after it, the nearest by row. Key points whose nearest right sample is
more than ``max_row_gap_px`` rows away are left out, and so are crossings whose relative place
along the right centreline (0 at the tip, 1 at the end) differs from the key point's along the
left one by more than ``max_arc_gap``: a tip whose row lies just outside the other view's
(a detector a pixel or two off) would otherwise pair with the far part of the thread where it
comes back to that row, and the order rule would carry the error down the whole thread.

`match_row_equal` is the pure function; `RowEqual` the plugin. The sub-pixel, order-optimal
variant is `suturekit.plugins.matchers.interpolated`.
"""
from __future__ import annotations

from typing import Any

import numpy as np
from pydantic import Field
from suturekit.framework.errors import ReconstructionError
from suturekit.framework.hookspecs import hookimpl
from suturekit.framework.plugin import Matcher, Params, StageContext

from .polyline import arc_length, clean_polyline


def keypoint_indices(count: int, keypoints: int) -> np.ndarray:
    """Indices of ``keypoints`` samples out of ``count``, evenly spaced, both ends included
    (one every ``count / keypoints`` samples; all of them when there are fewer)."""
    if count <= keypoints:
        return np.arange(count)
    return np.unique(np.round(np.linspace(0, count - 1, keypoints)).astype(np.intp))


def _row_minima(row_distance: np.ndarray) -> np.ndarray:
    """Indices where the row distance has a local minimum along the polyline (ends included);
    a flat minimum (several samples on the row) counts once, at its first sample."""
    d = row_distance
    n = len(d)
    if n == 1:
        return np.zeros(1, dtype=np.intp)
    # Collapse runs of equal values, then find minima of the run sequence.
    starts = np.concatenate([[0], np.flatnonzero(np.diff(d) != 0) + 1])
    runs = d[starts]
    lower_than_prev = np.concatenate([[True], runs[1:] < runs[:-1]])
    lower_than_next = np.concatenate([runs[:-1] < runs[1:], [True]])
    return starts[lower_than_prev & lower_than_next]


def _relative_arc(points: np.ndarray) -> np.ndarray:
    """Each sample's arc length from the first, as a fraction of the whole (0 for a single point)."""
    arc = arc_length(points)
    return arc / arc[-1] if arc[-1] > 0 else np.zeros(len(points))


def match_row_equal(
    left: np.ndarray, right: np.ndarray, *, keypoints: int = 60, max_row_gap_px: float = 1.0,
    max_arc_gap: float | None = 0.25,
) -> tuple[np.ndarray, np.ndarray]:
    """Pair ``keypoints`` left samples with right samples on the same rectified row.

    Returns ``(left_points, right_points)``, (K, 2) each, tip to end (see the module docstring).
    """
    L, R = clean_polyline(left), clean_polyline(right)
    if len(L) == 0 or len(R) == 0:
        return np.empty((0, 2)), np.empty((0, 2))
    place_left, place_right = _relative_arc(L), _relative_arc(R)
    pairs_left, pairs_right = [], []
    previous = -1
    for i in keypoint_indices(len(L), keypoints):
        row_distance = np.abs(R[:, 1] - L[i, 1])
        candidates = _row_minima(row_distance)
        candidates = candidates[row_distance[candidates] <= max_row_gap_px]
        if max_arc_gap is not None:
            candidates = candidates[np.abs(place_right[candidates] - place_left[i]) <= max_arc_gap]
        if len(candidates) == 0:
            continue
        after = candidates[candidates > previous]
        j = after[0] if len(after) else candidates[np.argmin(row_distance[candidates])]
        pairs_left.append(L[i])
        pairs_right.append(R[j])
        previous = max(previous, int(j))
    if not pairs_left:
        return np.empty((0, 2)), np.empty((0, 2))
    return np.asarray(pairs_left), np.asarray(pairs_right)


class RowEqualParams(Params):
    keypoints: int = Field(60, ge=2, description="number N of key points taken along the left centreline (one every K/N samples)")
    max_row_gap_px: float = Field(
        1.0, gt=0, le=20, description="a key point pairs only with a right sample at most this many rows away"
    )
    max_arc_gap: float | None = Field(
        0.25, gt=0, le=1, description="and only with one whose relative place along the right centreline (0 tip, 1 end) is within this of the key point's along the left (None: anywhere, the paper's rule)"
    )


class RowEqual(Matcher):
    """The paper's matcher: N key points paired with the right sample on the same rectified row."""

    name = "row-equal"
    Params = RowEqualParams

    def run(self, inputs: dict[str, Any], ctx: StageContext) -> dict[str, Any]:
        centerline = inputs["centerline"]
        left, right = match_row_equal(
            centerline["left"], centerline["right"],
            keypoints=self.params.keypoints, max_row_gap_px=self.params.max_row_gap_px,
            max_arc_gap=self.params.max_arc_gap,
        )
        if len(left) < 2:
            raise ReconstructionError(
                f"only {len(left)} key point pair(s) on equal rows between the left and right centrelines (need 2)",
                stage=ctx.stage,
            )
        return {"left": left, "right": right}


@hookimpl
def suturekit_register_plugins(register) -> None:
    register(RowEqual)
