"""``suturekit eval``: every scene scored, failures recorded, the report written."""
from __future__ import annotations

import json

import numpy as np

from suturekit.framework.cli import main


def test_eval_scores_every_scene(scene_set, tmp_path, capsys):
    out = tmp_path / "ev"
    code = main(["eval", "--data", str(scene_set), "--oracle-tip", "--out", str(out)])
    printed = capsys.readouterr().out
    assert code == 0 and "| overall | 3 |" in printed
    payload = json.loads((out / "eval.json").read_text())
    assert payload["oracle_tip"] and payload["pipeline"] == "paper" and len(payload["rows"]) == 3
    assert set(payload["summary"]["scenarios"]) == {"light", "dark", "tissue"}
    ok = [r for r in payload["rows"] if r["exit_status"] == 0]
    for row in ok:
        # the oracle tip is the truth tip, mapped to rectified pixels and back
        assert row["tip_error_px"] < 0.05
        assert row["length_error_pct"] >= 0 and row["centerline_error_px"] >= 0
    for row in payload["rows"]:
        assert row["exit_status"] in (0, 1) and (row["exit_status"] == 0) == ("error" not in row)
    assert (out / "eval.md").read_text().startswith("# paper on ")
    assert (out / "length_error.png").stat().st_size > 1000


def test_eval_bad_data_folder(tmp_path, capsys):
    code = main(["eval", "--data", str(tmp_path / "nothing"), "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "no such scene folder" in err[0]
    empty = tmp_path / "empty"
    empty.mkdir()
    assert main(["eval", "--data", str(empty)]) == 2


def test_detection_summary_counts_misses_and_failures():
    from suturekit.framework.evaluate import detection_summary

    truth = {"left": [100.0, 100.0], "right": [80.0, 100.0]}
    rows = [
        {"scenario": "light", "learned_tip": True, "truth_tip_px": truth, "image_size": [640, 480], "exit_status": 0,
         "detected_tip_px": {"left": [101.0, 100.0], "right": [80.0, 160.0]}},  # right view: 60 px off, a miss
        {"scenario": "dark", "learned_tip": True, "truth_tip_px": truth, "image_size": [640, 480], "exit_status": 1},
    ]
    det = detection_summary(rows)
    assert det["scenarios"]["light"]["true_positives"] == 1 and det["scenarios"]["light"]["false_positives"] == 1
    assert det["scenarios"]["dark"]["recall"] == 0.0
    overall = det["overall"]
    assert overall["images"] == 4 and overall["true_positives"] == 1 and overall["false_negatives"] == 3
    assert overall["median_tip_error_px"] == 1.0
    assert detection_summary([{"scenario": "x", "exit_status": 0}]) is None


def _failing_scene(folder):
    """A scene of the test plugins' world whose reconstruction fails after the detector found both
    tips: the right tip lies right of the left one (negative disparity)."""
    from helpers.scenes import write_pair

    write_pair(folder)
    truth = {"scenario": "light", "seed": 0, "length_mm": 10.0,
             "left": {"tip_px": [100.0, 120.0]}, "right": {"tip_px": [140.0, 120.0]}}
    (folder / "truth.json").write_text(json.dumps(truth))
    return folder


def test_a_scene_failing_after_detection_keeps_its_detected_tips(tmp_path, fake_plugins, fake_pipeline):
    from suturekit.framework.evaluate import detection_summary, run_scene
    from suturekit.framework.pipeline import load_pipeline

    scene = _failing_scene(tmp_path / "scene")
    pipeline = load_pipeline(fake_pipeline, ["detect.right=[140.0, 120.0]"], registry=fake_plugins)
    row = run_scene(scene, lambda truth: pipeline)
    assert row["exit_status"] == 1 and "reconstruct" in row["error"] and not row["success"]
    for view, expected in (("left", [100.0, 120.0]), ("right", [140.0, 120.0])):
        assert np.allclose(row["detected_tip_px"][view], expected, atol=0.5)
    det = detection_summary([row])
    assert det["overall"]["true_positives"] == 2 and det["overall"]["false_negatives"] == 0
    assert det["scenarios"]["light"]["f1"] == 1.0


def test_a_scene_whose_tracing_fails_counts_its_detected_tips(tmp_path, fake_plugins, fake_pipeline, monkeypatch):
    from helpers.fakeplugins import StraightTracer
    from suturekit.framework.errors import ReconstructionError
    from suturekit.framework.evaluate import detection_summary, run_scene
    from suturekit.framework.pipeline import load_pipeline

    def lost(self, inputs, ctx):
        raise ReconstructionError("the thread is lost")

    monkeypatch.setattr(StraightTracer, "run", lost)
    scene = _failing_scene(tmp_path / "scene")
    pipeline = load_pipeline(fake_pipeline, ["detect.right=[140.0, 120.0]"], registry=fake_plugins)
    row = run_scene(scene, lambda truth: pipeline)
    assert row["exit_status"] == 1 and row["error"].startswith("trace[") and "the thread is lost" in row["error"]
    det = detection_summary([row])
    assert det["overall"]["true_positives"] == 2 and det["overall"]["f1"] == 1.0


def test_a_scene_failing_in_the_detector_counts_as_missed(tmp_path, fake_plugins, fake_pipeline, monkeypatch):
    from helpers.fakeplugins import FixedTip
    from suturekit.framework.evaluate import detection_summary, run_scene
    from suturekit.framework.pipeline import load_pipeline

    scene = _failing_scene(tmp_path / "scene")
    found = FixedTip.detect
    # no candidate in the right view: the detector stage itself fails, before any tip is chosen
    monkeypatch.setattr(FixedTip, "detect", lambda self, image, ctx: found(self, image, ctx)[:0] if ctx.view == "right" else found(self, image, ctx))
    pipeline = load_pipeline(fake_pipeline, registry=fake_plugins)
    row = run_scene(scene, lambda truth: pipeline)
    assert row["exit_status"] == 1 and "detect[right]" in row["error"] and "detected_tip_px" not in row
    assert detection_summary([row])["overall"]["false_negatives"] == 2
