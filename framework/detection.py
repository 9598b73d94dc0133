"""Tip-detection metrics, the way the paper scores its detector (Section V-A, Table II).

A tip is labelled by a square box 32 px wide at 640x480 (the paper's label form); at another
resolution the same box is 32 * width / 640 px wide and 32 * height / 480 px tall. A candidate
counts as a detection when its box overlaps a truth box with IoU >= 0.5 (matched one to one,
Hungarian); precision, recall and F1 follow from the matched counts over all images, and the tip
error is the distance in full-resolution pixels between matched candidates and truths.

`evaluate_detector` runs a detector on scene folders (left.png, right.png, stereo.yml,
truth.json) exactly as a pipeline does - on the RECTIFIED images, the chosen tip after the
stereo reconciliation - and maps the candidates back to original pixels to compare them with
``truth[view]["tip_px"]``.
"""
from __future__ import annotations

import os
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from scipy.optimize import linear_sum_assignment

#: the paper's label box: 32 px square at the detector's 640x480 input
LABEL_BOX_PX = 32.0
LABEL_RESOLUTION = (640, 480)


def box_iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Pairwise intersection over union of boxes ``a`` (N, 4) and ``b`` (M, 4) as (N, M).

    Boxes are ``[x0, y0, x1, y1]`` with x0 <= x1, y0 <= y1 (continuous coordinates; a box of
    zero area has IoU 0 with everything). A single box (4,) is treated as (1, 4).
    """
    a = np.asarray(a, np.float64).reshape(-1, 4)
    b = np.asarray(b, np.float64).reshape(-1, 4)
    ix0 = np.maximum(a[:, None, 0], b[None, :, 0])
    iy0 = np.maximum(a[:, None, 1], b[None, :, 1])
    ix1 = np.minimum(a[:, None, 2], b[None, :, 2])
    iy1 = np.minimum(a[:, None, 3], b[None, :, 3])
    inter = np.clip(ix1 - ix0, 0, None) * np.clip(iy1 - iy0, 0, None)
    area_a = np.clip(a[:, 2] - a[:, 0], 0, None) * np.clip(a[:, 3] - a[:, 1], 0, None)
    area_b = np.clip(b[:, 2] - b[:, 0], 0, None) * np.clip(b[:, 3] - b[:, 1], 0, None)
    union = area_a[:, None] + area_b[None, :] - inter
    return np.where(union > 0, inter / np.where(union > 0, union, 1.0), 0.0)


def tip_box(x: float, y: float, image_size: tuple[int, int]) -> np.ndarray:
    """The paper's label box of a tip at (x, y) in an image of ``image_size`` (width, height):
    32 px square at 640x480, scaled to that image, centred on the tip. Returns [x0, y0, x1, y1]."""
    width, height = image_size
    half_w = 0.5 * LABEL_BOX_PX * width / LABEL_RESOLUTION[0]
    half_h = 0.5 * LABEL_BOX_PX * height / LABEL_RESOLUTION[1]
    return np.array([x - half_w, y - half_h, x + half_w, y + half_h], np.float64)


def _boxes(points: np.ndarray, image_size: tuple[int, int]) -> np.ndarray:
    return np.array([tip_box(px, py, image_size) for px, py in np.asarray(points, np.float64).reshape(-1, 2)]).reshape(-1, 4)


def match_tips(
    candidates: np.ndarray, truths: np.ndarray, image_size: tuple[int, int], iou: float = 0.5
) -> list[tuple[int, int]]:
    """One-to-one (Hungarian) matches ``(candidate index, truth index)`` between candidate points
    (N, 2+) and truth points (M, 2) whose label boxes overlap with IoU >= ``iou``. Among the
    matchings of largest size it keeps the one with the largest total IoU."""
    candidates = np.asarray(candidates, np.float64)
    truths = np.asarray(truths, np.float64).reshape(-1, 2)
    if candidates.size == 0 or len(truths) == 0:
        return []
    candidates = np.atleast_2d(candidates)
    overlap = box_iou(_boxes(candidates[:, :2], image_size), _boxes(truths, image_size))
    ok = overlap >= iou
    # Maximising the number of matches first, the IoU second: each valid pair earns 1 + IoU.
    gain = np.where(ok, 1.0 + overlap, 0.0)
    rows, cols = linear_sum_assignment(-gain)
    return [(int(r), int(c)) for r, c in zip(rows, cols) if ok[r, c]]


def detection_scores(
    predictions: Sequence[np.ndarray],
    truths: Sequence[np.ndarray],
    iou: float = 0.5,
    *,
    image_sizes: Sequence[tuple[int, int]] | tuple[int, int] = LABEL_RESOLUTION,
    threshold: float = 0.0,
) -> dict[str, Any]:
    """Precision, recall and F1 of tip candidates over a set of images (Table II), and tip errors.

    ``predictions[i]`` is image i's candidates (N, 3) as (x, y, confidence), ``truths[i]`` its
    truth tips (M, 2), both in that image's pixels; ``image_sizes`` gives each image's (width,
    height) (one pair for all), which fixes the label box size. Candidates with confidence below
    ``threshold`` are dropped. Returns ``precision``, ``recall``, ``f1`` (fractions; 1.0 when
    there is nothing to find and nothing was found), the counts ``true_positives``,
    ``false_positives``, ``false_negatives``, ``images``, the matched ``tip_errors_px`` (list) and
    their ``median_tip_error_px`` (NaN when nothing matched).
    """
    if len(predictions) != len(truths):
        raise ValueError(f"{len(predictions)} predictions but {len(truths)} truths")
    if isinstance(image_sizes, tuple) and len(image_sizes) == 2 and np.isscalar(image_sizes[0]):
        sizes = [tuple(image_sizes)] * len(truths)
    else:
        sizes = [tuple(s) for s in image_sizes]  # type: ignore[union-attr]
        if len(sizes) != len(truths):
            raise ValueError(f"{len(sizes)} image sizes for {len(truths)} images")
    tp = fp = fn = 0
    errors: list[float] = []
    for cand, truth, size in zip(predictions, truths, sizes):
        cand = np.asarray(cand, np.float64).reshape(-1, 3)
        cand = cand[cand[:, 2] >= threshold]
        truth = np.asarray(truth, np.float64).reshape(-1, 2)
        matches = match_tips(cand, truth, size, iou)
        tp += len(matches)
        fp += len(cand) - len(matches)
        fn += len(truth) - len(matches)
        errors += [float(np.hypot(*(cand[i, :2] - truth[j]))) for i, j in matches]
    precision = tp / (tp + fp) if tp + fp else (1.0 if fn == 0 else 0.0)
    recall = tp / (tp + fn) if tp + fn else 1.0
    f1 = 2 * precision * recall / (precision + recall) if precision + recall else 0.0
    return {
        "precision": precision,
        "recall": recall,
        "f1": f1,
        "true_positives": tp,
        "false_positives": fp,
        "false_negatives": fn,
        "images": len(truths),
        "tip_errors_px": errors,
        "median_tip_error_px": float(np.median(errors)) if errors else float("nan"),
    }


# ------------------------------------------------------------------------------- on scene folders
def _scene_list(scene_folders: str | os.PathLike | Iterable[str | os.PathLike]) -> list[Path]:
    from .evaluate import find_scenes

    if isinstance(scene_folders, (str, os.PathLike)):
        return find_scenes(scene_folders)
    scenes: list[Path] = []
    for folder in scene_folders:
        scenes += find_scenes(folder)
    return scenes


def evaluate_detector(
    scene_folders: str | os.PathLike | Iterable[str | os.PathLike],
    model: Any = None,
    *,
    iou: float = 0.5,
    rectify: bool = True,
    progress: bool = False,
) -> dict[str, Any]:
    """Score a tip detector on scene folders, per scenario and overall.

    ``scene_folders``: a folder of scenes, one scene, or a list of either. ``model``: None for the
    bundled LSTM model, a path to an ``.onnx`` model for the LSTM detector, or a `Detector`
    instance. Each view's rectified image (``rectify=False``: the original) goes through the
    detector; candidates are mapped back to original pixels and scored against the truth tip
    (`detection_scores`); ``chosen_errors_px`` / ``median_tip_error_px`` measure the tip the
    detector finally chooses (after the stereo reconciliation of both views), the one a pipeline
    uses. Precision, recall and F1 count the candidates at or above the detector's confidence
    threshold (a below-threshold fallback candidate still gives the chosen tip). Returns
    ``{"scenarios": {name: {...}}, "overall": {...}, "threshold": t, "rows": [...]}``, where each
    summary has ``precision``, ``recall``, ``f1``, ``median_tip_error_px``,
    ``median_candidate_error_px``, ``images`` and the counts, and each row is one view of one scene.
    """
    from .calibration import load_calibration
    from .errors import ReconstructionError
    from .io import load_image, read_json
    from .plugin import Detector, StageContext
    from .stereo import Rectification

    detector = model if isinstance(model, Detector) else _lstm_detector(model)
    scenes = _scene_list(scene_folders)
    iterator: Iterable[Path] = scenes
    if progress:
        from tqdm import tqdm

        iterator = tqdm(scenes, desc="detect", unit="scene")
    rows: list[dict[str, Any]] = []
    for scene in iterator:
        truth = read_json(scene / "truth.json", "truth.json")
        calib = load_calibration(scene / "stereo.yml")
        rect = Rectification.from_calibration(calib) if rectify else None
        outputs: dict[str, dict[str, Any]] = {}
        originals: dict[str, np.ndarray] = {}
        sizes: dict[str, tuple[int, int]] = {}
        for view in ("left", "right"):
            image = load_image(scene / f"{view}.png", view)
            sizes[view] = (image.shape[1], image.shape[0])
            if rect is not None:
                image = rect.rectify_image(image, view)
            ctx = StageContext(stage="detect", view=view, rng=np.random.default_rng(0), rectification=rect, image_shape=image.shape[:2])
            try:
                outputs[view] = detector.run({"image": image}, ctx)
            except ReconstructionError:
                outputs[view] = {"tip": None, "candidates": np.zeros((0, 3))}
        if all(outputs[v]["tip"] is not None for v in outputs):
            ctx = StageContext(stage="detect", view=None, rng=np.random.default_rng(0), rectification=rect)
            outputs = detector.reconcile(outputs, ctx)
        for view in ("left", "right"):
            cand = np.asarray(outputs[view]["candidates"], np.float64).reshape(-1, 3).copy()
            tip = outputs[view]["tip"]
            tip = None if tip is None else np.asarray(tip, np.float64).reshape(1, 2)
            if rect is not None and len(cand):
                cand[:, :2] = rect.to_original(cand[:, :2], view)
                tip = rect.to_original(tip, view) if tip is not None else None
            originals[view] = cand
            true_tip = np.asarray(truth[view]["tip_px"], np.float64).reshape(1, 2)
            rows.append({
                "scene": scene.name,
                "scenario": truth.get("scenario", "unknown"),
                "view": view,
                "image_size": sizes[view],
                "truth": true_tip[0].tolist(),
                "candidates": cand.tolist(),
                "tip": None if tip is None else tip[0].tolist(),
                "chosen_error_px": float("inf") if tip is None else float(np.hypot(*(tip[0] - true_tip[0]))),
            })
    threshold = getattr(detector, "threshold", None)
    threshold = float(threshold if threshold is not None else getattr(detector.params, "threshold", None) or 0.0)
    scenarios = sorted({r["scenario"] for r in rows})
    summary = {name: _summarise([r for r in rows if r["scenario"] == name], iou, threshold) for name in scenarios}
    return {"scenarios": summary, "overall": _summarise(rows, iou, threshold), "threshold": threshold, "rows": rows}


def _summarise(rows: list[dict[str, Any]], iou: float, threshold: float) -> dict[str, Any]:
    scores = detection_scores(
        [np.asarray(r["candidates"]).reshape(-1, 3) for r in rows],
        [np.asarray(r["truth"]).reshape(-1, 2) for r in rows],
        iou,
        image_sizes=[tuple(r["image_size"]) for r in rows],
        threshold=threshold,
    )
    chosen = np.array([r["chosen_error_px"] for r in rows], np.float64)
    return {
        "precision": scores["precision"],
        "recall": scores["recall"],
        "f1": scores["f1"],
        "median_tip_error_px": float(np.median(chosen)) if len(chosen) else float("nan"),
        "p95_tip_error_px": float(np.percentile(chosen, 95)) if len(chosen) else float("nan"),
        "median_candidate_error_px": scores["median_tip_error_px"],
        "images": scores["images"],
        "true_positives": scores["true_positives"],
        "false_positives": scores["false_positives"],
        "false_negatives": scores["false_negatives"],
    }


def _lstm_detector(model: Any) -> Any:
    from suturekit.plugins.detectors.lstm import LSTMDetector

    params = LSTMDetector.Params() if model is None else LSTMDetector.Params(model=str(model))
    return LSTMDetector(params)
