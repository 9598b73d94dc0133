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

A two-scale refiner (metadata ``input.scales`` = 2) also sees the image shrunk by
``input.context_scale`` (``CONTEXT_SCALE``, area average) in a second ``PATCH_PX`` patch around
the same point, i.e. nine times the area at a third of the resolution: enough of the surroundings to see that a short clutter
stroke ends on both sides within it, or that the thread goes on, where the full-resolution patch
shows one end only (the noise scenario's distractors).

The ONNX refiner takes ``patch`` (N, C·scales, PATCH_PX, PATCH_PX) float32 (`prepare_patches`;
the full-resolution channels first) and gives ``logit`` (N,) and ``offset`` (N, 2), the tip's
(x, y) from the patch centre in full-resolution pixels.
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
CONTEXT_SCALE = 3  # a two-scale refiner's second patch is of the image shrunk by this (unless its metadata says otherwise)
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


def shrink(image: np.ndarray, factor: float = CONTEXT_SCALE) -> np.ndarray:
    """``image`` (HxW[xC] float32) shrunk by ``factor`` with area averaging (a thread one pixel
    wide stays a fainter line instead of aliasing away)."""
    h, w = image.shape[:2]
    size = (max(1, round(w / factor)), max(1, round(h / factor)))
    return cv2.resize(np.asarray(image, np.float32), size, interpolation=cv2.INTER_AREA)


def to_shrunk_pixels(points: np.ndarray, image_shape: tuple[int, ...], shrunk_shape: tuple[int, ...]) -> np.ndarray:
    """(N, 2) points of an image of ``image_shape`` in the pixels of its `shrink`ed copy of
    ``shrunk_shape`` (pixel centres at integers, as cv2.resize maps them)."""
    scale = np.array([shrunk_shape[1] / image_shape[1], shrunk_shape[0] / image_shape[0]])
    return (np.asarray(points, np.float64).reshape(-1, 2) + 0.5) * scale - 0.5


def two_scale_patches(image: np.ndarray, shrunk: np.ndarray, centres: np.ndarray) -> np.ndarray:
    """(N, PATCH_PX, PATCH_PX, 2C) float32: the full-resolution patch around each centre, then the
    patch of the `shrink`ed image around the same point (channels stacked)."""
    image = np.asarray(image, np.float32)
    fine = extract_patches(image, centres)
    coarse = extract_patches(shrunk, to_shrunk_pixels(centres, image.shape, shrunk.shape))
    if image.ndim == 2:
        fine, coarse = fine[..., None], coarse[..., None]
    return np.concatenate([fine, coarse], axis=-1)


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


def weigh_by_prior(probability: np.ndarray, prior: np.ndarray, weight: float) -> np.ndarray:
    """The refiner's probability that a candidate is the tip, its log-odds raised by
    ``weight`` · log(prior): the LSTM's confidence (which saw the whole image at 640x480, the
    thread's course included) as a soft prior on what the patch alone cannot tell, e.g. the end of
    a clutter stroke from the thread's free end. ``weight`` = 0 leaves ``probability`` as it is."""
    p = np.clip(np.asarray(probability, np.float64), 1e-9, 1 - 1e-9)
    prior = np.clip(np.asarray(prior, np.float64), 1e-9, 1.0)
    return sigmoid(np.log(p / (1 - p)) + float(weight) * np.log(prior))


class TipRefiner:
    """An onnxruntime session of a refiner model and the two-look refinement of candidates."""

    def __init__(self, path: str | os.PathLike | None = None, threads: int = 1) -> None:
        path = Path(path) if path is not None else BUNDLED_REFINER
        self.session = open_session(
            path, threads, "tip refiner model not found (set refine = false to use the LSTM's candidates as they are)"
        )
        inputs = self.session.get_inputs()
        self.metadata: dict[str, Any] = dict(self.session.get_modelmeta().custom_metadata_map)
        self.scales = 2 if self.metadata.get("input.scales") == "2" else 1
        self.context_scale = float(self.metadata.get("input.context_scale", CONTEXT_SCALE))
        shape = inputs[0].shape if len(inputs) == 1 else None
        if (shape is None or len(shape) != 4 or not isinstance(shape[1], int) or shape[1] % self.scales
                or shape[1] // self.scales not in (1, 3) or tuple(shape[2:]) != (PATCH_PX, PATCH_PX)):
            raise UsageError(f"{path}: not a suturekit tip refiner (expected one input (N, {'|'.join(str(c * self.scales) for c in (1, 3))}, "
                             f"{PATCH_PX}, {PATCH_PX}))")
        self.path = path
        self.channels = int(shape[1]) // self.scales  # of the image it takes
        self.input_name = inputs[0].name
        self.per_image = self.metadata.get("input.standardise") == "image"

    def look(self, image: np.ndarray, centres: np.ndarray, stats: tuple[float, float] | None = None,
             shrunk: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """The tip probability at each centre (N,) and the tip's position (N, 2) the patch there
        points to. ``image``: float32 HxW[x3] in [0, 1], the channels the model takes;
        ``stats``: its `image_statistics` (computed when None and the model wants them);
        ``shrunk``: its `shrink`ed copy for a two-scale model (computed when None)."""
        centres = np.asarray(centres, np.float64).reshape(-1, 2)
        if len(centres) == 0:
            return np.zeros(0), np.zeros((0, 2))
        if self.per_image and stats is None:
            stats = image_statistics(image)
        if self.scales == 2:
            patches = two_scale_patches(image, shrink(image, self.context_scale) if shrunk is None else shrunk, centres)
        else:
            patches = extract_patches(image, centres)
        x = prepare_patches(patches, *(stats if self.per_image else (None, None)))
        logit, offset = self.session.run(None, {self.input_name: x})
        return sigmoid(np.asarray(logit, np.float64).reshape(-1)), centres + np.asarray(offset, np.float64).reshape(-1, 2)

    def refine(self, image: np.ndarray, candidates: np.ndarray, passes: int = 2, prior_weight: float = 0.0) -> np.ndarray:
        """Candidates (N, 3) (x, y, confidence) in ``image``'s pixels → the same candidates moved
        to where the refiner puts the tip, their confidence its probability there (with
        ``prior_weight`` > 0, weighed by their own confidence, `weigh_by_prior`), best first."""
        candidates = np.asarray(candidates, np.float64).reshape(-1, 3)
        points = candidates[:, :2].copy()
        probability = np.zeros(len(points))
        stats = image_statistics(image) if self.per_image else None
        shrunk = shrink(image, self.context_scale) if self.scales == 2 and len(points) else None
        for _ in range(max(1, passes)):
            probability, moved = self.look(image, points, stats, shrunk)
            points = moved
        # the probability is that of the last look, taken at the position before the last move:
        # a look from the tip itself (offset ~0) is the one trained to say "tip here"
        if prior_weight > 0:
            probability = weigh_by_prior(probability, candidates[:, 2], prior_weight)
        out = np.concatenate([points, probability[:, None]], axis=1)
        return out[np.argsort(-out[:, 2], kind="stable")]
