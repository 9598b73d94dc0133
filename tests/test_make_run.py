"""What `make run` does: the default pipeline on the bundled sample pair, end to end."""
from __future__ import annotations

import json

from rerun.chunk import RrdReader
from suturekit.framework.api import sample_pair
from suturekit.framework.cli import main


def test_default_run_on_the_sample(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    code = main(["run"])
    captured = capsys.readouterr()
    assert code == 0, captured.err
    truth = json.loads(sample_pair()["truth"].read_text())
    result = json.loads((tmp_path / "out" / "result.json").read_text())
    line = captured.out.strip()
    assert line.startswith(f"length {result['length_mm']:.2f} mm (truth {truth['length_mm']:.2f} mm, error ")
    assert "recording out/run.rrd" in line
    assert abs(result["length_mm"] - truth["length_mm"]) / truth["length_mm"] < 0.02
    for view in ("left", "right"):
        tip = result[view]["tip_px"]
        assert max(abs(a - b) for a, b in zip(tip, truth[view]["tip_px"])) < 3.0
    paths = {chunk.entity_path for chunk in RrdReader(tmp_path / "out" / "run.rrd").stream()}
    assert {"/left/image", "/left/enhance/response", "/left/arrival/time", "/left/trace/centerline", "/world/thread"} <= paths
