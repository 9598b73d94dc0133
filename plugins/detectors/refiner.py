"""The final choice among the LSTM's candidates: a second look at full resolution, run with
onnxruntime (no torch).

The CNN + LSTM (Section II, `suturekit.plugins.detectors.lstm`) sees the image at 640x480,
where the thread's free end and the end that dives under the tissue (a thin, fading tail)
look alike, and where a cell-level feature places a tip to a few pixels only. Each candidate it
proposes is looked at again, as TensorBox's rezoom does with its fine features, but in the
image itself: a ``PATCH_PX`` square patch of the image given (no resizing) centred on the
candidate goes through a small CNN (`suturekit.plugins.detectors.model.TipPatchNet`) that
says whether the free end lies at the patch centre (a logit) and where it lies (an offset in
pixels). The candidate moves by the offset and the patch is looked at once more from there
(``passes``); the last look's probability is the candidate's confidence.

The ONNX refiner takes ``patch`` (N, C, PATCH_PX, PATCH_PX) float32 (`prepare_patches`) and
gives ``logit`` (N,) and ``offset`` (N, 2), the tip's (x, y) from the patch centre in pixels.
"""
from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from suturekit.framework.errors import UsageError

from ._onnx import open_session

PATCH_PX = 64  # the patch side in the image's own pixels
REACH_PX = 24.0  # the largest offset the refiner predicts (the CNN output is bounded to it)
SQUASH = 4.0  # as the LSTM model's input (`suturekit.plugins.detectors.lstm.squash`)
MIN_STD = 0.02
BUNDLED_REFINER = Path(__file__).with_name("lstm_refiner.onnx")
REFINER_FORMAT = "suturekit.tip-refiner/1"


def extract_patches(image: np.ndarray, centres: np.ndarray, size: int = PATCH_PX) -> np.ndarray:
    """(N, size, size[, C]) float32 patches of ``image`` (HxW[xC] float32) centred on
    ``centres`` (N, 2) (x, y) at sub-pixel precision (bilinear; beyond the border the edge
    pixels repeat, as in a rectified image)."""
    image = np.asarray(image, np.float32)
    centres = np.asarray(centres, np.float64).reshape(-1, 2)
    out = np.empty((len(centres), size, size) + image.shape[2:], np.float32)
    half = (size - 1) / 2.0
    for i, (x, y) in enumerate(centres):
        shift = np.array([[1.0, 0.0, x - half], [0.0, 1.0, y - half]])
        patch = cv2.warpAffine(image, shift, (size, size), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                               borderMode=cv2.BORDER_REPLICATE)
        out[i] = patch.reshape(out.shape[1:])
    return out


def image_statistics(image: np.ndarray, step: int = 4) -> tuple[float, float]:
    """Mean and deviation of an image (float32 in [0, 1]) from every ``step``-th pixel."""
    sample = np.asarray(image, np.float32)[step // 2::step, step // 2::step]
    return float(sample.mean()), float(sample.std())


def prepare_patches(patches: np.ndarray, mean: float | None = None, std: float | None = None) -> np.ndarray:
    """(N, H, W[, C]) float32 patches in [0, 1] → (N, C, H, W): standardised by the whole image's
    ``mean`` and ``std`` (`image_statistics`; None: each patch's own), the deviation floored at
    ``MIN_STD``, then squashed into (-SQUASH, SQUASH), so that a dark thread on a plain light
    board and one on tissue give inputs of one range. The image's statistics, not the patch's,
    keep a faint distractor faint next to the thread (the noise scenario's clutter)."""
    x = np.asarray(patches, np.float32)
    if x.ndim == 3:
        x = x[..., None]
    mean = x.mean(axis=(1, 2, 3), keepdims=True) if mean is None else np.float32(mean)
    std = np.maximum(x.std(axis=(1, 2, 3), keepdims=True) if std is None else np.float32(std), MIN_STD)
    z = np.float32(SQUASH) * np.tanh((x - mean) / std / np.float32(SQUASH))
    return np.ascontiguousarray(z.transpose(0, 3, 1, 2), dtype=np.float32)


def sigmoid(x: np.ndarray) -> np.ndarray:
    return 1.0 / (1.0 + np.exp(-np.clip(x, -60, 60)))


class TipRefiner:
    """An onnxruntime session of a refiner model and the two-look refinement of candidates."""

    def __init__(self, path: str | os.PathLike | None = None, threads: int = 1) -> None:
        path = Path(path) if path is not None else BUNDLED_REFINER
        self.session = open_session(
            path, threads, "tip refiner model not found (set refine = false to use the LSTM's candidates as they are)"
        )
        inputs = self.session.get_inputs()
        shape = inputs[0].shape if len(inputs) == 1 else None
        if shape is None or len(shape) != 4 or shape[1] not in (1, 3) or tuple(shape[2:]) != (PATCH_PX, PATCH_PX):
            raise UsageError(f"{path}: not a suturekit tip refiner (expected one input (N, 1|3, {PATCH_PX}, {PATCH_PX}))")
        self.path = path
        self.channels = int(shape[1])
        self.input_name = inputs[0].name
        self.metadata: dict[str, Any] = dict(self.session.get_modelmeta().custom_metadata_map)
        self.per_image = self.metadata.get("input.standardise") == "image"

    def look(self, image: np.ndarray, centres: np.ndarray, stats: tuple[float, float] | None = None) -> tuple[np.ndarray, np.ndarray]:
        """The tip probability at each centre (N,) and the tip's position (N, 2) the patch there
        points to. ``image``: float32 HxW[x3] in [0, 1], the channels the model takes;
        ``stats``: its `image_statistics` (computed when None and the model wants them)."""
        centres = np.asarray(centres, np.float64).reshape(-1, 2)
        if len(centres) == 0:
            return np.zeros(0), np.zeros((0, 2))
        if self.per_image and stats is None:
            stats = image_statistics(image)
        x = prepare_patches(extract_patches(image, centres), *(stats if self.per_image else (None, None)))
        logit, offset = self.session.run(None, {self.input_name: x})
        return sigmoid(np.asarray(logit, np.float64).reshape(-1)), centres + np.asarray(offset, np.float64).reshape(-1, 2)

    def refine(self, image: np.ndarray, candidates: np.ndarray, passes: int = 2) -> np.ndarray:
        """Candidates (N, 3) (x, y, confidence) in ``image``'s pixels → the same candidates moved
        to where the refiner puts the tip, their confidence its probability there, best first."""
        candidates = np.asarray(candidates, np.float64).reshape(-1, 3)
        points = candidates[:, :2].copy()
        probability = np.zeros(len(points))
        stats = image_statistics(image) if self.per_image else None
        for _ in range(max(1, passes)):
            probability, moved = self.look(image, points, stats)
            points = moved
        # the probability is that of the last look, taken at the position before the last move:
        # a look from the tip itself (offset ~0) is the one trained to say "tip here"
        out = np.concatenate([points, probability[:, None]], axis=1)
        return out[np.argsort(-out[:, 2], kind="stable")]
