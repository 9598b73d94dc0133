"""Executing an ablation: local processes or Dask, a disk cache per (variant, scene)."""
from __future__ import annotations

import uuid
from pathlib import Path
from typing import Any

from .ablation import Ablation, cached_row, run_task, task_key
from .io import json_data, write_json_atomic


def run_ablation(
    ablation: Ablation,
    scenes: list[Path],
    out: Path,
    *,
    executor: str = "local",
    workers: int = 1,
    scheduler: str | None = None,
    progress: bool = False,
) -> list[dict[str, Any]]:
    """Every (variant, scene) row, from the cache where it holds one; new rows are cached as they
    finish, so a killed run loses nothing that finished."""
    cache = out / "cache"
    cache.mkdir(parents=True, exist_ok=True)
    rows: dict[tuple[int, int], dict[str, Any]] = {}
    todo: list[tuple[int, int, str]] = []
    for vi, variant in enumerate(ablation.variants):
        for si, scene in enumerate(scenes):
            key = task_key(variant, scene, ablation.oracle_tip)
            row = cached_row(cache, key)
            if row is None:
                todo.append((vi, si, key))
            else:  # two variants may resolve to one config: the row is this variant's
                rows[(vi, si)] = {**row, "variant": variant.name}

    bar = None
    if progress and len(todo) > 1:
        from tqdm import tqdm

        bar = tqdm(total=len(todo), desc="ablate", unit="run")

    def finish(vi: int, si: int, key: str, row: dict[str, Any]) -> None:
        # exactly what the cache holds, so a resumed run's rows equal an uninterrupted one's
        row = json_data({"variant": ablation.variants[vi].name, **row})
        write_json_atomic(cache / f"{key}.json", row)
        rows[(vi, si)] = row
        if bar is not None:
            bar.update(1)

    def args_of(vi: int, si: int) -> tuple[Any, ...]:
        v = ablation.variants[vi]
        return (v.data, f"{ablation.source} [{v.source}]", str(scenes[si]), ablation.oracle_tip)

    if todo:
        if executor == "dask":
            _run_dask(todo, args_of, finish, workers, scheduler)
        elif workers <= 1 or len(todo) == 1:
            for vi, si, key in todo:
                finish(vi, si, key, run_task(*args_of(vi, si)))
        else:
            _run_processes(todo, args_of, finish, workers)
    if bar is not None:
        bar.close()
    return [rows[(vi, si)] for vi in range(len(ablation.variants)) for si in range(len(scenes))]


def _run_processes(todo, args_of, finish, workers: int) -> None:
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor, as_completed

    with ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn")) as pool:
        futures = {pool.submit(run_task, *args_of(vi, si)): (vi, si, key) for vi, si, key in todo}
        for fut in as_completed(futures):
            vi, si, key = futures[fut]
            finish(vi, si, key, fut.result())


def _run_dask(todo, args_of, finish, workers: int, scheduler: str | None) -> None:
    try:
        from distributed import Client, LocalCluster, as_completed
    except ImportError:
        from .errors import UsageError

        raise UsageError("--executor dask needs the [dask] extra: pip install 'suturekit[dask]'") from None
    cluster = None
    if scheduler:
        client = Client(scheduler)
    else:
        cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=None)
        client = Client(cluster)
    try:
        futures = {}
        for vi, si, key in todo:
            fut = client.submit(run_task, *args_of(vi, si), key=f"suturekit-{key}-{uuid.uuid4().hex[:6]}", pure=False)
            futures[fut] = (vi, si, key)
        for fut in as_completed(list(futures)):
            vi, si, key = futures[fut]
            finish(vi, si, key, fut.result())
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


def record_side_by_side(ablation: Ablation, scene: Path, path: Path) -> Path:
    """One recording with every variant on one scene, under ``variants/<name>/...``, in a grid."""
    import rerun.blueprint as rrb

    from .api import _with_manual_tips
    from .errors import SuturekitError
    from .evaluate import scene_paths
    from .io import load_stereo, read_json
    from .pipeline import validate_pipeline
    from .recording import RunRecording
    from .runner import Runner

    paths = scene_paths(scene)
    truth = read_json(paths["truth"], "truth.json")
    left, right, calib = load_stereo(paths["left"], paths["right"], paths["calib"])
    tmp = path.with_name(f".{path.name}.tmp")
    recording = RunRecording(tmp, recording_id=f"suturekit-ablation-{uuid.uuid4()}")
    views = []
    try:
        for variant in ablation.variants:
            data = variant.data
            if ablation.oracle_tip:
                data = _with_manual_tips(data, {v: truth[v]["tip_px"] for v in ("left", "right")})
            pipeline = validate_pipeline(data, source=variant.source)
            sub = recording.with_prefix(f"variants/{variant.name}")
            try:
                Runner(pipeline).run(left, right, calib, recording=sub)
            except SuturekitError as exc:
                sub.log("error", sub.rr.TextDocument(str(exc)))
            views.append(
                rrb.Vertical(
                    rrb.Spatial2DView(name=f"{variant.name} left", origin=f"variants/{variant.name}/left"),
                    rrb.Spatial3DView(name=f"{variant.name} 3D", origin=f"variants/{variant.name}/world"),
                )
            )
        recording.send_blueprint(rrb.Blueprint(rrb.Grid(*views), collapse_panels=True))
    finally:
        recording.close()
    tmp.replace(path)
    return path
