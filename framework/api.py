"""Calling suturekit from your own code.

    from suturekit import run_pipeline
    out = run_pipeline("paper", "L.png", "R.png", "stereo.yml", tips={"left": (x, y), "right": (x, y)})
    out.result["length_mm"], out.result["points_mm"]
"""
from __future__ import annotations

import json
import os
import uuid
from collections.abc import Mapping, Sequence
from importlib import resources
from pathlib import Path
from typing import Any

from .errors import UsageError
from .io import load_stereo, write_json_atomic
from .pipeline import Pipeline, apply_overrides, read_toml, resolve_pipeline_path, validate_pipeline
from .recording import RunRecording, default_blueprint
from .registry import Registry
from .runner import Runner, RunOutput


def sample_pair() -> dict[str, Path]:
    """Paths of the bundled sample scene (left, right, calib, truth)."""
    root = Path(str(resources.files("suturekit.data") / "sample"))
    paths = {"left": root / "left.png", "right": root / "right.png", "calib": root / "stereo.yml", "truth": root / "truth.json"}
    missing = [k for k in ("left", "right", "calib") if not paths[k].is_file()]
    if missing:
        raise UsageError(f"{root}: the bundled sample pair is missing ({', '.join(missing)}); reinstall suturekit")
    return paths


def parse_point(text: str, option: str) -> tuple[float, float]:
    try:
        x, y = (float(v) for v in text.split(","))
    except ValueError:
        raise UsageError(f"{option} {text!r}: expected X,Y in pixels, e.g. {option} 640.5,360") from None
    return x, y


def prepare_pipeline(
    spec: str | os.PathLike = "paper",
    *,
    overrides: Sequence[str] = (),
    tips: Mapping[str, Sequence[float]] | None = None,
    registry: Registry | None = None,
) -> Pipeline:
    """Load and validate a pipeline; ``tips`` ({"left": (x, y), "right": (x, y)}, original
    pixels) replaces the detector stage with the manual detector at those points."""
    path = resolve_pipeline_path(str(spec))
    data = read_toml(path)
    data = apply_overrides(data, list(overrides), source=str(path))
    if tips:
        data = _with_manual_tips(data, tips)
    return validate_pipeline(data, source=str(path), registry=registry)


def _with_manual_tips(data: dict[str, Any], tips: Mapping[str, Sequence[float]]) -> dict[str, Any]:
    from .registry import default_registry

    stages = dict(data.get("stages") or {})
    registry = default_registry()
    detectors = [n for n, s in stages.items() if isinstance(s, dict) and "detector" in registry.kinds_of(str(s.get("plugin")))]
    name = detectors[0] if detectors else "detect"
    params = {"left": [float(v) for v in tips["left"]], "right": [float(v) for v in tips["right"]]}
    stages[name] = {"plugin": "manual", "params": params, **({"inputs": stages[name]["inputs"]} if name in stages and "inputs" in stages[name] else {})}
    return {**data, "stages": stages}


def _manual_without_points(pipeline: Pipeline) -> bool:
    stage = pipeline.stage_of_kind("detector")
    return stage.plugin.name == "manual" and (stage.params.left is None or stage.params.right is None)  # type: ignore[attr-defined]


def run_pipeline(
    pipeline: str | os.PathLike | Pipeline = "paper",
    left: str | os.PathLike | None = None,
    right: str | os.PathLike | None = None,
    calib: str | os.PathLike | None = None,
    *,
    tips: Mapping[str, Sequence[float]] | None = None,
    overrides: Sequence[str] = (),
    out: str | os.PathLike | None = None,
    rerun: bool = True,
) -> RunOutput:
    """Run a pipeline on a stereo pair (the bundled sample when no files are given).

    With ``out``, writes ``out/result.json`` (atomically) and, unless ``rerun=False``,
    ``out/run.rrd``. Raises `UsageError` for bad input (nothing computed) and
    `ReconstructionError` when no thread could be reconstructed (no result.json).
    """
    on_sample = (left, right, calib) == (None, None, None)
    if on_sample:
        sample = sample_pair()
        left, right, calib = sample["left"], sample["right"], sample["calib"]
    elif None in (left, right, calib):
        raise UsageError("--left, --right and --calib go together (or none of them, for the bundled sample)")
    if not isinstance(pipeline, Pipeline):
        spec = pipeline
        pipeline = prepare_pipeline(spec, overrides=overrides, tips=tips)
        if on_sample and not tips and _manual_without_points(pipeline):
            # the sample ships its labelled tips (as a user's clicks would be)
            truth = json.loads(sample["truth"].read_text())
            tips = {v: truth[v]["tip_px"] for v in ("left", "right")}
            pipeline = prepare_pipeline(spec, overrides=overrides, tips=tips)
    left_img, right_img, calibration = load_stereo(left, right, calib)  # type: ignore[arg-type]
    runner = Runner(pipeline)

    out_dir = Path(out) if out is not None else None
    recording = RunRecording(None)
    rrd_tmp = rrd_final = None
    if out_dir is not None:
        out_dir.mkdir(parents=True, exist_ok=True)
        stale = out_dir / "result.json"
        if stale.exists():
            stale.unlink()  # a failed run must not leave an earlier run's result looking current
        if rerun:
            rrd_final = out_dir / "run.rrd"
            rrd_tmp = out_dir / f".run.rrd.{os.getpid()}.tmp"
            recording = RunRecording(rrd_tmp, recording_id=f"suturekit-{uuid.uuid4()}")
            recording.send_blueprint(default_blueprint(pipeline))
    try:
        output = runner.run(left_img, right_img, calibration, recording=recording)
    finally:
        recording.close()
        if rrd_tmp is not None and rrd_tmp.exists():
            os.replace(rrd_tmp, rrd_final)  # kept on failure too: the recording shows how far it got
    if out_dir is not None:
        write_json_atomic(out_dir / "result.json", output.result)
    return output
