"""Ablations: validation before any scene, the rows, resuming from the cache, Dask = local."""
from __future__ import annotations

import json

import pytest
from suturekit.framework import ablation as ablation_mod
from suturekit.framework.ablation import load_ablation
from suturekit.framework.ablation_run import run_ablation
from suturekit.framework.cli import main
from suturekit.framework.errors import ConfigError
from suturekit.framework.evaluate import find_scenes
from suturekit.framework.report import write_ablation_report

ABLATION_2X2 = """
base = "paper"
oracle_tip = true
[ablation]
product = { enhance = ["frangi", "sato"], arrival = ["fmm", "mfmm"] }
"""


@pytest.fixture
def ablation_file(tmp_path):
    path = tmp_path / "ab.toml"
    path.write_text(ABLATION_2X2)
    return path


def test_variants_are_expanded_and_named(ablation_file):
    ab = load_ablation(ablation_file)
    assert [v.name for v in ab.variants] == ["base", "frangi_fmm", "frangi_mfmm", "sato_fmm", "sato_mfmm"]
    sato = ab.variants[3].pipeline
    assert sato.stages["enhance"].plugin.name == "sato" and sato.stages["arrival"].plugin.name == "fmm"
    # the swap keeps the stage's wiring
    assert str(sato.stages["arrival"].inputs["source"]) == "detect.tip"
    assert ab.oracle_tip


def test_exclude_and_named_variant(tmp_path):
    path = tmp_path / "ab.toml"
    path.write_text(ABLATION_2X2 + 'exclude = [{ enhance = "sato", arrival = "fmm" }]\n'
                    '[ablation.variants.frangi-fine]\nstages.enhance = { plugin = "frangi", params = { sigmas = [0.5, 1.0, 1.5] } }\n')
    ab = load_ablation(path)
    names = [v.name for v in ab.variants]
    assert "sato_fmm" not in names and names[-1] == "frangi-fine"
    assert ab.variants[-1].pipeline.stages["enhance"].params.sigmas == (0.5, 1.0, 1.5)


def test_bad_variants_fail_before_any_scene_runs(tmp_path, monkeypatch):
    calls = []
    monkeypatch.setattr(ablation_mod, "run_task", lambda *a: calls.append(a))
    path = tmp_path / "bad.toml"
    path.write_text('base = "paper"\n[ablation]\nproduct = { enhance = ["frangi", "franji"] }\n'
                    '[ablation.variants.x]\nstages.match = { plugin = "row-equal", params = { keypoints = 0 } }\n')
    with pytest.raises(ConfigError) as info:
        load_ablation(path)
    errs = info.value.errors
    assert any("unknown plugin 'franji'; did you mean 'frangi'?" in e for e in errs)
    assert any("[ablation.variants.x]" in e and "keypoints" in e for e in errs)
    code = main(["ablate", str(path), "--data", str(tmp_path), "--out", str(tmp_path / "o")])
    assert code == 2 and calls == []


def test_swap_must_stay_within_kind(tmp_path):
    path = tmp_path / "kind.toml"
    path.write_text('base = "paper"\n[ablation]\nproduct = { enhance = ["mfmm"] }\n')
    with pytest.raises(ConfigError):
        load_ablation(path)


def _report(out):
    return (out / "report.md").read_text(), (out / "report.csv").read_text()


def test_rows_resume_and_same_report(ablation_file, scene_set, tmp_path, monkeypatch):
    ab = load_ablation(ablation_file)
    scenes = find_scenes(scene_set)
    out = tmp_path / "out"
    real = ablation_mod.run_task
    done = []

    def dying(*args):
        if len(done) == 7:
            raise KeyboardInterrupt  # the run is killed mid-way
        done.append(args)
        return real(*args)

    monkeypatch.setattr("suturekit.framework.ablation_run.run_task", dying)
    with pytest.raises(KeyboardInterrupt):
        run_ablation(ab, scenes, out, workers=1)
    assert len(list((out / "cache").glob("*.json"))) == 7

    counted = []
    monkeypatch.setattr("suturekit.framework.ablation_run.run_task", lambda *a: counted.append(a) or real(*a))
    rows = run_ablation(ab, scenes, out, workers=1)
    assert len(counted) == 15 - 7  # only what had not finished
    assert len(rows) == 15 and [r["variant"] for r in rows[:3]] == ["base"] * 3
    assert {r["scene"] for r in rows} == {s.name for s in scenes}
    write_ablation_report(out, ab, rows)
    first = _report(out)

    counted.clear()
    rows_again = run_ablation(ab, scenes, out, workers=1)
    assert counted == [] and rows_again == rows
    write_ablation_report(out, ab, rows_again)
    assert _report(out) == first
    assert (out / "length_error.png").stat().st_size > 1000
    assert first[0].count("| sato_mfmm |") >= 1 and "ranking" in first[0]


def test_dask_gives_the_same_numbers_as_local(scene_set, tmp_path):
    pytest.importorskip("distributed")
    path = tmp_path / "small.toml"
    path.write_text('base = "paper"\noracle_tip = true\n[ablation]\nproduct = { arrival = ["fmm"] }\n')
    ab = load_ablation(path)
    scenes = find_scenes(scene_set)[:2]
    local = run_ablation(ab, scenes, tmp_path / "local", workers=1)
    dask = run_ablation(ab, scenes, tmp_path / "dask", executor="dask", workers=2)

    def numbers(rows):
        return [{k: v for k, v in r.items() if k not in ("time_s", "timings_s")} for r in rows]

    assert json.dumps(numbers(local), sort_keys=True) == json.dumps(numbers(dask), sort_keys=True)


def test_side_by_side_recording(scene_set, tmp_path):
    from rerun.chunk import RrdReader
    from suturekit.framework.ablation_run import record_side_by_side

    path = tmp_path / "ab.toml"
    path.write_text('base = "paper"\noracle_tip = true\n[ablation]\nproduct = { arrival = ["fmm", "mfmm"] }\n')
    ab = load_ablation(path)
    scene = find_scenes(scene_set)[0]
    rrd = record_side_by_side(ab, scene, tmp_path / "ablation.rrd")
    reader = RrdReader(rrd)
    paths = {c.entity_path for c in reader.stream()}
    for name in ("base", "fmm", "mfmm"):
        assert f"/variants/{name}/left/image" in paths and f"/variants/{name}/left/arrival/time" in paths
    assert reader.blueprints()
    assert not list(tmp_path.glob(".*.tmp"))


def test_every_shipped_ablation_loads_and_validates():
    from suturekit.framework.pipeline import builtin_files, builtin_pipelines

    shipped = sorted(set(builtin_files()) - set(builtin_pipelines()))
    assert {"ablation-paper", "ablation-best"} <= set(shipped)
    for name in shipped:
        ablation = load_ablation(name)
        names = [v.name for v in ablation.variants]
        assert "base" in names and len(names) >= 2 and len(set(names)) == len(names), name
