"""Scoring results against truth (paper Tables III, IV, VI) and summarising."""
from __future__ import annotations

import copy
import math

import numpy as np
import pytest
from suturekit.framework.scoring import point_to_polyline_distances, score, summarize
from suturekit.framework.synth import layout_scene


@pytest.fixture(scope="module")
def truth():
    return layout_scene(4, "porcine", length_mm=80.0, size=(640, 360)).truth()


def _as_result(truth):
    result = {k: copy.deepcopy(truth[k]) for k in ("length_mm", "points_mm", "left", "right")}
    result["schema"] = "suturekit.result/1"
    return result


def test_truth_as_result_scores_zero(truth):
    row = score(_as_result(truth), truth)
    for name in ("tip_error_px", "end_error_px", "centerline_error_px", "centerline_error_max_px",
                 "length_error_mm", "length_error_pct", "shape_error_mm", "shape_error_max_mm"):
        assert row[name] == pytest.approx(0.0, abs=1e-9), name
    assert row["success"] is True and row["scenario"] == "porcine"


def test_shifting_every_pixel_by_3_4_is_5_px(truth):
    result = _as_result(truth)
    for view in ("left", "right"):
        v = result[view]
        v["tip_px"] = [v["tip_px"][0] + 3, v["tip_px"][1] + 4]
        v["end_px"] = [v["end_px"][0] + 3, v["end_px"][1] + 4]
        v["centerline_px"] = (np.asarray(v["centerline_px"]) + [3, 4]).tolist()
    row = score(result, truth)
    for name in ("tip_error_px", "tip_error_px_left", "tip_error_px_right", "end_error_px"):
        assert row[name] == pytest.approx(5.0)
    # each truth point is at most 5 px from the shifted line (its own shifted copy), and more
    # than 0 (the shift is not along the thread everywhere)
    assert 0.5 < row["centerline_error_px"] <= 5.0 + 1e-9
    assert row["centerline_error_max_px"] <= 5.0 + 1e-9
    assert row["length_error_mm"] == pytest.approx(0.0)


def test_shift_across_a_straight_line_is_exact():
    xs = np.linspace(10, 300, 200)
    line = np.stack([xs, np.full_like(xs, 50.0)], axis=1)
    points = np.stack([xs, np.zeros_like(xs), np.full_like(xs, 200.0)], axis=1)
    view = {"tip_px": line[0].tolist(), "end_px": line[-1].tolist(), "centerline_px": line.tolist()}
    truth = {"scenario": "x", "seed": 0, "length_mm": 290.0, "points_mm": points.tolist(), "left": view, "right": view}
    shifted = {"tip_px": (line[0] + [3, 4]).tolist(), "end_px": (line[-1] + [3, 4]).tolist(),
               "centerline_px": (line + [3, 4]).tolist()}
    result = {"length_mm": 290.0, "points_mm": points.tolist(), "left": shifted, "right": shifted}
    row = score(result, truth)
    assert row["tip_error_px"] == pytest.approx(5.0)
    # away from the ends the distance to the shifted line is the shift across it: 4 px
    interior = point_to_polyline_distances(line[20:180], line + [3, 4])
    np.testing.assert_allclose(interior, 4.0)
    assert 4.0 <= row["centerline_error_px"] <= 5.0


def test_scaling_the_3d_points_by_1_01_is_1_percent(truth):
    result = _as_result(truth)
    points = np.asarray(truth["points_mm"])
    centroid = points.mean(axis=0)
    scaled = centroid + 1.01 * (points - centroid)
    result["points_mm"] = scaled.tolist()
    result["length_mm"] = float(np.linalg.norm(np.diff(scaled, axis=0), axis=1).sum())
    row = score(result, truth)
    assert row["length_error_pct"] == pytest.approx(1.0, rel=1e-6)
    assert row["length_error_mm"] == pytest.approx(0.8, rel=1e-6)
    assert row["success"] is True
    assert 0.0 < row["shape_error_mm"] <= 0.01 * np.linalg.norm(points - centroid, axis=1).max() + 1e-9
    # without length_mm the length comes from the points
    del result["length_mm"]
    assert score(result, truth)["length_error_pct"] == pytest.approx(1.0, rel=1e-6)


def test_success_threshold_and_failures(truth):
    result = _as_result(truth)
    result["length_mm"] = truth["length_mm"] * 1.06
    assert score(result, truth)["success"] is False
    failed = score(None, truth)
    assert failed["success"] is False and math.isnan(failed["tip_error_px"])


def test_random_points_are_seeded(truth):
    result = _as_result(truth)
    result["left"]["centerline_px"] = (np.asarray(result["left"]["centerline_px"]) + [0, 2.0])[::7].tolist()
    a, b, c = score(result, truth, 1), score(result, truth, 1), score(result, truth, 2)
    assert a["centerline_error_px_left"] == b["centerline_error_px_left"]
    assert a["centerline_error_px_left"] != c["centerline_error_px_left"]


def test_summarize_per_scenario_and_overall():
    rows = [
        {"scenario": "light", "tip_error_px": 1.0, "length_error_pct": 1.0, "success": True},
        {"scenario": "light", "tip_error_px": 3.0, "length_error_pct": 7.0, "success": False},
        {"scenario": "porcine", "tip_error_px": 8.0, "length_error_pct": 2.0, "success": True},
        {"scenario": "porcine", "tip_error_px": math.nan, "length_error_pct": math.nan, "success": False},
    ]
    summary = summarize(rows)
    light = summary["scenarios"]["light"]
    assert light["count"] == 2 and light["success_rate"] == 0.5
    assert light["tip_error_px"] == {"mean": 2.0, "median": 2.0, "max": 3.0}
    porcine = summary["scenarios"]["porcine"]
    assert porcine["tip_error_px"]["mean"] == 8.0 and porcine["success_rate"] == 0.5
    overall = summary["overall"]
    assert overall["count"] == 4 and overall["success_rate"] == 0.5
    assert overall["tip_error_px"]["max"] == 8.0 and overall["tip_error_px"]["median"] == 3.0
    assert math.isnan(overall["shape_error_mm"]["mean"])
