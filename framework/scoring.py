"""Scoring a result against a scene's truth, as the paper scores (Sec. V, Tables III, IV, VI).

Pure functions over the contract's dicts (result.json, truth.json):

- tip and end error: pixel distance between the predicted and true tip / end (Table III's
  exit-point error), per view and the mean of both views;
- 2D centreline error: 10 random truth centreline points per view (drawn with a seeded rng, as
  the paper's 10 manually picked points), each point's distance to the predicted polyline
  (point-to-segment); mean and max in pixels (Table IV);
- 3D length error: ``|L_pred - L_true|`` in mm and in % of the true length (Table VI), and
  success when within 5 %;
- 3D shape error: the mean (and max) distance from the truth's 3D points to the predicted 3D
  polyline, mm.

`summarize` aggregates score rows per scenario and overall.
"""
from __future__ import annotations

import math
from collections.abc import Iterable, Mapping

import numpy as np

from .reconstruct import polyline_length

VIEWS = ("left", "right")
CENTERLINE_SAMPLES = 10
SUCCESS_LENGTH_PCT = 5.0

METRICS = (
    "tip_error_px", "tip_error_px_left", "tip_error_px_right",
    "end_error_px", "end_error_px_left", "end_error_px_right",
    "centerline_error_px", "centerline_error_max_px",
    "centerline_error_px_left", "centerline_error_px_right",
    "length_error_mm", "length_error_pct", "shape_error_mm", "shape_error_max_mm",
)


def point_to_polyline_distances(points: np.ndarray, polyline: np.ndarray) -> np.ndarray:
    """(N,) distance of each of ``points`` (N, D) to the polyline (M, D): to its nearest segment
    (a single vertex when M == 1)."""
    points = np.asarray(points, np.float64)
    polyline = np.asarray(polyline, np.float64)
    if polyline.ndim != 2 or len(polyline) == 0:
        raise ValueError("the polyline has no points")
    if len(polyline) == 1:
        return np.linalg.norm(points - polyline[0], axis=1)
    a = polyline[:-1]
    d = polyline[1:] - a
    length_sq = np.maximum((d * d).sum(axis=1), 1e-300)
    out = np.empty(len(points))
    block = max(1, 2_000_000 // max(len(a), 1))  # bounds the (block, M, D) temporaries
    for start in range(0, len(points), block):
        p = points[start: start + block]
        rel = p[:, None, :] - a[None, :, :]
        t = np.clip((rel * d[None]).sum(axis=2) / length_sq[None], 0.0, 1.0)
        gap = rel - t[..., None] * d[None]
        out[start: start + block] = np.sqrt((gap * gap).sum(axis=2).min(axis=1))
    return out




def _failed(truth: Mapping) -> dict:
    row = {name: math.nan for name in METRICS}
    row.update(scenario=truth.get("scenario", ""), seed=truth.get("seed"), truth_length_mm=float(truth["length_mm"]),
               success=False)
    return row


def score(result: Mapping | None, truth: Mapping, rng_seed: int = 0) -> dict:
    """Score one result against its truth; ``result=None`` (no reconstruction) scores a failure
    (every metric NaN, ``success`` False). The random centreline points depend only on
    ``rng_seed`` and the truth, so every method is scored on the same points."""
    if result is None:
        return _failed(truth)
    row: dict = {"scenario": truth.get("scenario", ""), "seed": truth.get("seed"),
                 "truth_length_mm": float(truth["length_mm"])}
    rng = np.random.default_rng(rng_seed)
    samples = []
    for view in VIEWS:
        true_view, pred_view = truth[view], result[view]
        for key, name in (("tip_px", "tip_error_px"), ("end_px", "end_error_px")):
            row[f"{name}_{view}"] = float(np.linalg.norm(np.subtract(pred_view[key], true_view[key])))
        true_line = np.asarray(true_view["centerline_px"], np.float64)
        picks = rng.choice(len(true_line), size=min(CENTERLINE_SAMPLES, len(true_line)), replace=False)
        distances = point_to_polyline_distances(true_line[np.sort(picks)], np.asarray(pred_view["centerline_px"]))
        row[f"centerline_error_px_{view}"] = float(distances.mean())
        samples.append(distances)
    for name in ("tip_error_px", "end_error_px"):
        row[name] = float(np.mean([row[f"{name}_{view}"] for view in VIEWS]))
    all_samples = np.concatenate(samples)
    row["centerline_error_px"] = float(all_samples.mean())
    row["centerline_error_max_px"] = float(all_samples.max())
    true_points = np.asarray(truth["points_mm"], np.float64)
    pred_points = np.asarray(result["points_mm"], np.float64)
    true_length = float(truth["length_mm"])
    pred_length = float(result["length_mm"]) if result.get("length_mm") is not None else polyline_length(pred_points)
    row["length_mm"] = pred_length
    row["length_error_mm"] = abs(pred_length - true_length)
    row["length_error_pct"] = 100.0 * row["length_error_mm"] / true_length
    shape = point_to_polyline_distances(true_points, pred_points)
    row["shape_error_mm"] = float(shape.mean())
    row["shape_error_max_mm"] = float(shape.max())
    row["success"] = bool(row["length_error_pct"] <= SUCCESS_LENGTH_PCT)
    return row


def _aggregate(rows: list[Mapping]) -> dict:
    out: dict = {"count": len(rows),
                 "success_rate": float(np.mean([bool(r.get("success")) for r in rows])) if rows else math.nan}
    for name in METRICS:
        values = np.array([r.get(name, math.nan) for r in rows], np.float64)
        finite = values[np.isfinite(values)]
        if finite.size:
            out[name] = {"mean": float(finite.mean()), "median": float(np.median(finite)), "max": float(finite.max())}
        else:
            out[name] = {"mean": math.nan, "median": math.nan, "max": math.nan}
    return out


def summarize(rows: Iterable[Mapping]) -> dict:
    """Per scenario and overall: the count, the success rate (failures count as unsuccessful)
    and the mean, median and max of every metric (over the rows where it is defined)."""
    rows = list(rows)
    scenarios: dict[str, list] = {}
    for r in rows:
        scenarios.setdefault(str(r.get("scenario", "")), []).append(r)
    return {"overall": _aggregate(rows), "scenarios": {name: _aggregate(group) for name, group in sorted(scenarios.items())}}
