"""Labelled tip images for training and scoring the learned detector (torch-free).

Three layouts of a data folder are understood (checked in this order):

1. **labels.json** in the folder: one JSON list, an entry per image, paths relative to the folder::

       [{"image": "img001.png", "boxes": [[x0, y0, x1, y1], ...]}, ...]

   Each box is the paper's label (Section V-A): a square around one thread tip, in the pixels of
   that image file as stored (x right, y down, pixel centres at integers); the tip is the box
   centre, so only the centre matters (32 px wide at 640x480 in the paper, 64x48 at 1280x960).
   An image with ``"boxes": []`` shows no tip (a negative example). An optional
   ``"negatives": [[x, y], ...]`` lists hard negatives: points that look like a tip but are not
   (the thread's other end, where it enters the tissue); training crops visit them often.
2. **Scene folders** (the folder itself or its sub-folders hold ``truth.json``, as the synthetic
   generator writes them): both ``left.png`` and ``right.png`` are used, with
   ``truth[view]["tip_px"]`` as the single tip of each and ``truth[view]["end_px"]`` (the
   thread's other end) as a hard negative; each view also rectified with ``stereo.yml`` (the
   image a pipeline gives its detector), tips mapped alike.
3. **One JSON per image**: ``img001.png`` beside ``img001.json`` holding
   ``{"boxes": [[x0, y0, x1, y1], ...]}``.
"""
from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from suturekit.framework.errors import UsageError

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".tif", ".tiff", ".bmp")


@dataclass(frozen=True)
class LabelledImage:
    """One training image: its file, its tips (M, 2) in that file's pixels, a group name (the
    scene's scenario, or "labels"), and hard negatives (K, 2): points that look like a tip but
    are not (where the thread enters the tissue), which training crops visit often."""

    path: Path
    tips: np.ndarray = field(repr=False)
    group: str = "labels"
    negatives: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)), repr=False)
    #: (calibration file, view): use the image rectified with it, points mapped alike, as a
    #: pipeline hands images to its detector
    rectify: tuple[Path, str] | None = None


def _boxes_to_tips(boxes: Any, where: str) -> np.ndarray:
    try:
        arr = np.asarray(boxes, np.float64)
    except (TypeError, ValueError):
        raise UsageError(f"{where}: 'boxes' must be a list of [x0, y0, x1, y1]") from None
    if arr.size == 0:
        return np.zeros((0, 2))
    if arr.ndim != 2 or arr.shape[1] != 4 or not np.all(np.isfinite(arr)):
        raise UsageError(f"{where}: 'boxes' must be a list of [x0, y0, x1, y1] (got shape {arr.shape})")
    if np.any(arr[:, 2] < arr[:, 0]) or np.any(arr[:, 3] < arr[:, 1]):
        raise UsageError(f"{where}: a box has x1 < x0 or y1 < y0 (expected [x0, y0, x1, y1])")
    return np.stack([(arr[:, 0] + arr[:, 2]) / 2, (arr[:, 1] + arr[:, 3]) / 2], axis=1)


def _points(points: Any, where: str) -> np.ndarray:
    try:
        arr = np.asarray(points, np.float64).reshape(-1, 2)
    except (TypeError, ValueError):
        raise UsageError(f"{where}: expected a list of [x, y]") from None
    if not np.all(np.isfinite(arr)):
        raise UsageError(f"{where}: expected finite [x, y] points")
    return arr


def _read_json(path: Path) -> Any:
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise UsageError(f"{path}: cannot read ({exc.strerror})") from None
    except json.JSONDecodeError as exc:
        raise UsageError(f"{path}: invalid JSON (line {exc.lineno}: {exc.msg})") from None


def read_label_list(path: Path) -> list[LabelledImage]:
    """The images of a ``labels.json`` (layout 1)."""
    entries = _read_json(path)
    if not isinstance(entries, list):
        raise UsageError(f"{path}: expected a JSON list of {{\"image\": ..., \"boxes\": [...]}}")
    images = []
    for i, entry in enumerate(entries):
        where = f"{path}[{i}]"
        if not isinstance(entry, dict) or "image" not in entry or "boxes" not in entry:
            raise UsageError(f"{where}: expected {{\"image\": \"file.png\", \"boxes\": [[x0, y0, x1, y1], ...]}}")
        image = path.parent / str(entry["image"])
        if not image.is_file():
            raise UsageError(f"{where}: image {image} not found")
        negatives = _points(entry.get("negatives", []), f"{where}.negatives")
        images.append(LabelledImage(image, _boxes_to_tips(entry["boxes"], where), str(entry.get("group", "labels")), negatives))
    return images


def read_scenes(scenes: list[Path], rectified: bool = False) -> list[LabelledImage]:
    """Both views of each scene folder (layout 2); with ``rectified``, each view a second time
    as the pipeline's detector sees it: rectified with the scene's ``stereo.yml``."""
    images = []
    for scene in scenes:
        truth = _read_json(scene / "truth.json")
        for view in ("left", "right"):
            where = f"{scene / 'truth.json'}: {view}.tip_px"
            try:
                tip = np.asarray(truth[view]["tip_px"], np.float64).reshape(1, 2)
            except (KeyError, TypeError, ValueError):
                raise UsageError(f"{where} missing or not [x, y]") from None
            image = scene / f"{view}.png"
            if not image.is_file():
                raise UsageError(f"{image}: {view} image of the scene not found")
            end = truth[view].get("end_px")
            negatives = _points([end] if end is not None else [], f"{scene / 'truth.json'}: {view}.end_px")
            group = str(truth.get("scenario", "unknown"))
            images.append(LabelledImage(image, tip, group, negatives))
            if rectified:
                images.append(LabelledImage(image, tip, group, negatives, rectify=(scene / "stereo.yml", view)))
    return images


def read_image_jsons(folder: Path) -> list[LabelledImage]:
    """Images with a same-named JSON beside them (layout 3)."""
    images = []
    for image in sorted(p for p in folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES):
        label = image.with_suffix(".json")
        if label.is_file():
            data = _read_json(label)
            if not isinstance(data, dict) or "boxes" not in data:
                raise UsageError(f"{label}: expected {{\"boxes\": [[x0, y0, x1, y1], ...]}}")
            images.append(LabelledImage(image, _boxes_to_tips(data["boxes"], str(label)), "labels"))
    return images


def find_labelled_images(data: str | os.PathLike, rectified: bool = False) -> list[LabelledImage]:
    """Every labelled image under ``data`` (see the module docstring for the layouts), in a fixed
    order (sorted paths), so training is deterministic. ``rectified``: scene views also rectified
    (`read_scenes`)."""
    root = Path(data)
    if not root.is_dir():
        raise UsageError(f"{root}: no such data folder")
    if (root / "labels.json").is_file():
        images = read_label_list(root / "labels.json")
    elif (root / "truth.json").is_file():
        images = read_scenes([root], rectified)
    elif scenes := sorted(p.parent for p in root.glob("*/truth.json")):
        images = read_scenes(scenes, rectified)
    else:
        images = read_image_jsons(root)
    if not images:
        raise UsageError(
            f"{root}: no labelled images (expected labels.json, scene folders with truth.json, or img.png + img.json pairs)"
        )
    return images
