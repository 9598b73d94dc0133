"""Running a pipeline over a folder of scenes and scoring it (``suturekit eval``, ablations).

A scene folder holds left.png, right.png, stereo.yml and truth.json (the contract). Each scene is
run, scored with `suturekit.framework.scoring.score`, and the rows summarised per scenario and
overall; a scene that fails is a row with its error (and counts as a failure), never a crash.
"""
from __future__ import annotations

import os
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from .errors import ReconstructionError, SuturekitError, UsageError
from .io import load_stereo, read_json
from .pipeline import Pipeline


def find_scenes(data: str | os.PathLike) -> list[Path]:
    """Scene folders under ``data`` (itself a scene, or a folder of scenes), sorted by name."""
    root = Path(data)
    if not root.is_dir():
        raise UsageError(f"{root}: no such scene folder")
    if (root / "truth.json").is_file():
        return [root]
    scenes = sorted(p.parent for p in root.glob("*/truth.json"))
    if not scenes:
        raise UsageError(f"{root}: no scenes (folders with left.png, right.png, stereo.yml, truth.json)")
    return scenes


def scene_paths(scene: Path) -> dict[str, Path]:
    return {"left": scene / "left.png", "right": scene / "right.png", "calib": scene / "stereo.yml", "truth": scene / "truth.json"}


def run_scene(
    scene: Path,
    make_pipeline: Callable[[dict[str, Any]], Pipeline],
    *,
    runner_cache: dict[str, Any] | None = None,
    score_seed: int = 0,
) -> dict[str, Any]:
    """Run and score one scene. ``make_pipeline(truth)`` gives the pipeline (oracle tips use the
    truth). Runners are reused across scenes through ``runner_cache`` (keyed by config digest), so
    models load once."""
    from .runner import Runner
    from .scoring import score

    paths = scene_paths(scene)
    truth = read_json(paths["truth"], "truth.json")
    row: dict[str, Any] = {"scene": scene.name, "scenario": truth.get("scenario", "unknown")}
    t0 = time.perf_counter()
    try:
        pipeline = make_pipeline(truth)
        if pipeline.stage_of_kind("detector").plugin.name != "manual":
            row.update(learned_tip=True, truth_tip_px={v: truth[v]["tip_px"] for v in ("left", "right")})
        left, right, calib = load_stereo(paths["left"], paths["right"], paths["calib"])
        row["image_size"] = list(calib.image_size)
        cache = runner_cache if runner_cache is not None else {}
        runner = cache.get(pipeline.digest())
        if runner is None:
            runner = cache[pipeline.digest()] = Runner(pipeline)
        output = runner.run(left, right, calib)
    except (ReconstructionError, SuturekitError) as exc:
        row.update(score(None, truth), error=str(exc), exit_status=exc.exit_status)
        if row.get("learned_tip") and exc.detected_tips_px is not None:
            # a later stage failed: the detector's own tips still count for the detection scores
            row["detected_tip_px"] = exc.detected_tips_px
        row["time_s"] = time.perf_counter() - t0
        return row
    row.update(score(output.result, truth, rng_seed=score_seed))
    if row.get("learned_tip"):  # keep the chosen tips for the detection scores
        row["detected_tip_px"] = {v: output.result[v]["tip_px"] for v in ("left", "right")}
    row["exit_status"] = 0
    row["time_s"] = time.perf_counter() - t0
    row["timings_s"] = output.result["timings_s"]
    return row


def detection_summary(rows: Sequence[dict[str, Any]]) -> dict[str, Any] | None:
    """Precision, recall, F1 (IoU >= 0.5 with the paper's 32 px boxes, Table II) and the median
    tip error of the chosen tips, per scenario and overall; None when no row has a learned tip.
    The tips are the detector's (``detected_tip_px``), kept also when a later stage failed; a run
    that failed before its detector gave a tip counts as a missed tip."""
    from .detection import detection_scores

    scored = [r for r in rows if r.get("learned_tip") and "image_size" in r]
    if not scored:
        return None

    def scores(group: list[dict[str, Any]]) -> dict[str, Any]:
        preds, truths, sizes = [], [], []
        for r in group:
            for v in ("left", "right"):
                if "detected_tip_px" in r:
                    preds.append(np.array([[*r["detected_tip_px"][v], 1.0]]))
                    truths.append(np.array([r["truth_tip_px"][v]]))
                    sizes.append(tuple(r["image_size"]))
                else:  # the run failed before its detector gave a tip
                    preds.append(np.zeros((0, 3)))
                    truths.append(np.array([r["truth_tip_px"][v]]))
                    sizes.append(tuple(r["image_size"]))
        if not truths:
            return {}
        out = detection_scores(preds, truths, image_sizes=sizes)
        out.pop("tip_errors_px", None)
        return out

    groups: dict[str, list[dict[str, Any]]] = {}
    for r in scored:
        groups.setdefault(str(r.get("scenario")), []).append(r)
    return {"overall": scores(scored), "scenarios": {k: scores(v) for k, v in sorted(groups.items())}}


def evaluate(
    scenes: Sequence[Path],
    make_pipeline: Callable[[dict[str, Any]], Pipeline],
    *,
    progress: bool = False,
) -> list[dict[str, Any]]:
    """Every scene, in order; a tqdm bar when ``progress`` and more than one scene."""
    cache: dict[str, Any] = {}
    rows = []
    iterator: Any = scenes
    if progress and len(scenes) > 1:
        from tqdm import tqdm

        iterator = tqdm(scenes, desc="eval", unit="pair")
    for scene in iterator:
        rows.append(run_scene(scene, make_pipeline, runner_cache=cache))
    return rows
