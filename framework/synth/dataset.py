"""Writing scenes (left.png, right.png, stereo.yml, truth.json) and whole data sets."""
from __future__ import annotations

import json
import os
import shutil
from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np

from ..calibration import save_calibration
from ..errors import UsageError
from .scenarios import SCENARIOS
from .scene import Scene, generate_scene, resolve_style

PNG_COMPRESSION = 1  # zlib level: the fastest; level 9 would save about 15 % at 30 times the time


def scene_seed(seed: int, index: int) -> int:
    """The seed of scene ``index`` of a data set seeded ``seed`` (a 32-bit hash of both)."""
    return int(np.random.SeedSequence([int(seed), int(index)]).generate_state(1, np.uint32)[0])


def truth_json(truth: dict) -> str:
    """truth.json's text: one key per line, each array on one line (compact, diff-friendly)."""
    lines = []
    for key, value in truth.items():
        if isinstance(value, dict):
            inner = ",\n".join(f"    {json.dumps(k)}: {json.dumps(v, separators=(',', ':'))}" for k, v in value.items())
            lines.append(f"  {json.dumps(key)}: {{\n{inner}\n  }}")
        else:
            lines.append(f"  {json.dumps(key)}: {json.dumps(value, separators=(',', ':'))}")
    return "{\n" + ",\n".join(lines) + "\n}\n"


def _write_png(path: Path, image: np.ndarray, compression: int) -> None:
    ok, data = cv2.imencode(".png", image, [cv2.IMWRITE_PNG_COMPRESSION, int(compression)])
    if not ok:
        raise OSError(f"{path}: could not encode PNG")
    path.write_bytes(data.tobytes())


def write_scene(scene: Scene, folder: str | os.PathLike, png_compression: int = PNG_COMPRESSION) -> Path:
    """Write a scene folder atomically: everything goes into a temporary sibling folder that is
    then renamed into place (replacing an existing folder of that name)."""
    folder = Path(folder)
    folder.parent.mkdir(parents=True, exist_ok=True)
    tmp = folder.with_name(f".{folder.name}.tmp-{os.getpid()}")
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir()
    try:
        _write_png(tmp / "left.png", scene.left, png_compression)
        _write_png(tmp / "right.png", scene.right, png_compression)
        save_calibration(scene.calibration, tmp / "stereo.yml")
        (tmp / "truth.json").write_text(truth_json(scene.truth), encoding="utf-8")
        if folder.exists():
            old = folder.with_name(f".{folder.name}.old-{os.getpid()}")
            os.rename(folder, old)
            os.rename(tmp, folder)
            shutil.rmtree(old)
        else:
            os.rename(tmp, folder)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return folder


def generate_dataset(out: str | os.PathLike, count: int, seed: int, scenarios: Sequence[str] | None = None,
                     lengths_mm: Sequence[float] | None = None, size: tuple[int, int] = (1280, 720),
                     progress: bool = False, workers: int = 1) -> list[Path]:
    """Render ``count`` scenes into ``out/NNNN-<scenario>/``, on ``workers`` processes.

    Scene ``i`` has seed `scene_seed(seed, i)`, scenario ``scenarios[i % len(scenarios)]``
    (default: all of `SCENARIOS`) and length ``lengths_mm[i % len(lengths_mm)]`` (default: drawn
    from the paper's 50, 80 and 100 mm). Returns the scene folders in order.
    """
    names = list(scenarios) if scenarios else list(SCENARIOS)
    for name in names:
        resolve_style(name)  # a one-line UsageError for an unknown name, before any work
    if count < 1:
        raise UsageError(f"scene count must be at least 1 (got {count})")
    if int(seed) < 0:
        raise UsageError(f"seed must be a non-negative integer (got {seed})")
    lengths = list(lengths_mm) if lengths_mm else [None]
    out = Path(out)
    folders = []
    from tqdm import tqdm

    jobs = [(scene_seed(seed, i), names[i % len(names)], lengths[i % len(lengths)], size, out / f"{i:04d}-{names[i % len(names)]}")
            for i in range(count)]
    with tqdm(total=count, desc="synth", unit="scene", disable=not progress) as bar:
        if workers <= 1 or count == 1:
            for job in jobs:
                folders.append(_render_and_write(*job))
                bar.update(1)
        else:
            # Each scene depends only on its own seed: the bytes are the same on any number of workers.
            import multiprocessing as mp
            from concurrent.futures import ProcessPoolExecutor

            with ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn")) as pool:
                for folder in pool.map(_render_and_write, *zip(*jobs)):
                    folders.append(folder)
                    bar.update(1)
    return folders


def _render_and_write(seed: int, scenario: str, length_mm: float | None, size: tuple[int, int], folder: Path) -> Path:
    return write_scene(generate_scene(seed, scenario, length_mm, size), folder)
