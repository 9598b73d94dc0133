"""A whole run with the test plugins: result.json per the contract and the Rerun recording."""
from __future__ import annotations

import json

import numpy as np
import pytest
from helpers.scenes import write_pair
from suturekit.framework.cli import main

CONTRACT_KEYS = {"schema", "pipeline", "stages", "length_mm", "points_mm", "left", "right", "timings_s"}


@pytest.fixture
def run_dir(tmp_path, fake_plugins, fake_pipeline, capsys):
    pair = write_pair(tmp_path / "in")
    out = tmp_path / "out"
    code = main(["run", "--left", str(pair["left"]), "--right", str(pair["right"]), "--calib", str(pair["calib"]),
                 "--pipeline", str(fake_pipeline), "--out", str(out)])
    captured = capsys.readouterr()
    assert code == 0, captured.err
    assert captured.out.startswith("length ") and "run.rrd" in captured.out
    return out


def test_result_json_follows_the_contract(run_dir):
    result = json.loads((run_dir / "result.json").read_text())
    assert set(result) == CONTRACT_KEYS
    assert result["schema"] == "suturekit.result/1" and result["pipeline"] == "fake"
    assert result["stages"]["trace"] == {"plugin": "straight", "params": {"length_px": 60.0}}
    assert set(result["timings_s"]) >= {"detect", "enhance", "arrival", "trace", "match", "rectify", "reconstruct", "total"}
    # the ideal rig: f = 400 px, B = 60 mm, disparity 20 px -> Z = 1200 mm; 60 px -> 180 mm
    points = np.array(result["points_mm"])
    assert points.shape[1] == 3 and np.allclose(points[:, 2], 1200.0, rtol=1e-3)
    assert result["length_mm"] == pytest.approx(180.0, rel=5e-3)
    assert result["left"]["tip_px"] == pytest.approx([100.0, 120.0], abs=1e-3)
    assert result["right"]["tip_px"] == pytest.approx([80.0, 120.0], abs=1e-3)
    assert result["left"]["end_px"] == pytest.approx([160.0, 120.0], abs=1e-3)
    assert len(result["left"]["centerline_px"]) == 31
    assert not list(run_dir.glob(".*tmp*")), "temporary files left behind"


def test_recording_holds_every_output_and_round_trips(run_dir):
    from rerun.chunk import RrdReader

    result = json.loads((run_dir / "result.json").read_text())
    reader = RrdReader(run_dir / "run.rrd")
    paths = {}
    static = set()
    for chunk in reader.stream():
        paths.setdefault(chunk.entity_path, []).append(chunk)
        if chunk.is_static:
            static.add(chunk.entity_path)
    expected = {
        "/left/image", "/right/image", "/left/enhance/response", "/left/enhance/mask", "/left/arrival/time",
        "/right/arrival/time", "/left/detect/tip", "/left/detect/candidates", "/left/trace/centerline",
        "/right/trace/end", "/left/trace/debug_line", "/right/trace/paired_end", "/left/match/keypoints", "/right/match/keypoints",
        "/world/thread", "/world/keypoints", "/world/cameras/left", "/world/cameras/right",
    }
    assert expected <= set(paths), sorted(expected - set(paths))
    assert {"/world/cameras/left", "/world/cameras/right"} <= static
    (chunk,) = paths["/world/thread"]
    batch = chunk.to_record_batch()
    positions = np.array(batch.column("Points3D:positions").to_pylist()[0], dtype=np.float32)
    assert np.array_equal(positions, np.array(result["points_mm"], dtype=np.float32))
    assert "pair" in chunk.timeline_names
    assert reader.blueprints(), "no blueprint in the recording"


def test_no_rerun_writes_no_recording(tmp_path, fake_plugins, fake_pipeline, capsys):
    pair = write_pair(tmp_path / "in")
    out = tmp_path / "out"
    code = main(["run", "--left", str(pair["left"]), "--right", str(pair["right"]), "--calib", str(pair["calib"]),
                 "--pipeline", str(fake_pipeline), "--out", str(out), "--no-rerun"])
    assert code == 0 and (out / "result.json").exists() and not (out / "run.rrd").exists()


def test_reconstruction_failure_exits_1_without_result(tmp_path, fake_plugins, fake_pipeline, capsys):
    pair = write_pair(tmp_path / "in")
    out = tmp_path / "out"
    # right tip to the right of the left one: negative disparity everywhere
    code = main(["run", "--left", str(pair["left"]), "--right", str(pair["right"]), "--calib", str(pair["calib"]),
                 "--pipeline", str(fake_pipeline), "--out", str(out), "--set", "detect.right=[140.0, 120.0]"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 1 and len(err) == 1 and "reconstruct" in err[0], err
    assert not (out / "result.json").exists()
    assert (out / "run.rrd").exists()  # the recording of how far it got stays, for debugging


def test_same_input_same_output(tmp_path, fake_plugins, fake_pipeline, capsys):
    pair = write_pair(tmp_path / "in")
    results = []
    for i in range(2):
        out = tmp_path / f"out{i}"
        assert main(["run", "--left", str(pair["left"]), "--right", str(pair["right"]), "--calib", str(pair["calib"]),
                     "--pipeline", str(fake_pipeline), "--out", str(out), "--no-rerun"]) == 0
        r = json.loads((out / "result.json").read_text())
        r.pop("timings_s")
        results.append(r)
    assert results[0] == results[1]
