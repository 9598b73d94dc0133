"""Training the learned tip detector: data, augmentation, the Hungarian loss (eq. 1), the loop,
checkpoints and the ONNX export. Needs the ``[train]`` extra (torch, onnx).

Deterministic by seed: the weights come from ``torch.manual_seed(seed)``, the order of the images
in epoch e from ``numpy.random.default_rng([seed, e])`` and the augmentation of image i in epoch
e from ``default_rng([seed, e, i])``, so a run resumed from a checkpoint sees the same data in
the same order as one that never stopped.
"""
from __future__ import annotations

import math
import os
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import torch
from scipy.optimize import linear_sum_assignment
from suturekit.framework.errors import UsageError
from suturekit.framework.io import load_image

from .labels import LabelledImage, find_labelled_images
from .lstm import (
    CELL_PX,
    GRID_SHAPE,
    INPUT_SIZE,
    MODEL_FORMAT,
    SQUASH,
    content_window,
    image_to_float,
    resize_to_input,
    standardize,
    to_input_pixels,
)
from .model import ExportedTipNet, TipNet

OPSET = 17
VAL_EVERY = 5  # epochs between scorings of --val


# ------------------------------------------------------------------------------------------ data
@dataclass
class TipImages:
    """Images resized to 640x480 as uint8 (N, 480, 640[, 3]), their tips at 640x480, the
    original sizes, groups and hard negatives (see `LabelledImage`)."""

    images: np.ndarray
    tips: list[np.ndarray]
    sizes: list[tuple[int, int]]
    groups: list[str]
    negatives: list[np.ndarray] | None = None  # hard negatives at 640x480

    def __len__(self) -> int:
        return len(self.images)


def loaded_views(labelled: Sequence[LabelledImage], progress: bool = False, desc: str = "load"):
    """Each labelled image read, as (image, tips, negatives), rectified (points too) when it is
    a scene view with a calibration, as the detector sees it; a progress bar if asked."""
    items: Any = labelled
    if progress:
        from tqdm import tqdm

        items = tqdm(labelled, desc=desc, unit="img", leave=False)
    for item in items:
        raw = load_image(item.path, "training")
        tips, negatives = item.tips, item.negatives
        if item.rectify is not None:
            raw, tips, negatives = _rectified(raw, tips, negatives, *item.rectify)
        yield raw, tips, negatives


def load_tip_images(labelled: Sequence[LabelledImage], channels: int = 1, progress: bool = False) -> TipImages:
    """Read, convert (grey or BGR) and resize every image once; tips go to 640x480 pixels."""
    shape = (len(labelled), INPUT_SIZE[1], INPUT_SIZE[0]) + ((3,) if channels == 3 else ())
    images = np.empty(shape, np.uint8)
    tips, sizes, negatives = [], [], []
    for i, (raw, item_tips, item_negatives) in enumerate(loaded_views(labelled, progress, "load")):
        size = (raw.shape[1], raw.shape[0])
        small = resize_to_input(image_to_float(raw, channels))
        images[i] = np.clip(small * 255.0 + 0.5, 0, 255).astype(np.uint8)
        tips.append(to_input_pixels(item_tips, size))
        negatives.append(to_input_pixels(item_negatives, size))
        sizes.append(size)
    return TipImages(images, tips, sizes, [item.group for item in labelled], negatives)


@dataclass(frozen=True)
class Photometry:
    """One draw of the photometric augmentation (applied in this order)."""

    gamma: float
    contrast: float
    brightness: float
    gains: np.ndarray  # per channel
    blur_sigma: float  # 0: none
    noise_sigma: float  # 0: none

    @classmethod
    def draw(cls, rng: np.random.Generator, channels: int) -> Photometry:
        return cls(
            gamma=float(rng.uniform(0.6, 1.6)), contrast=float(rng.uniform(0.6, 1.4)), brightness=float(rng.uniform(-0.15, 0.15)),
            gains=rng.uniform(0.8, 1.2, size=channels).astype(np.float32) if channels == 3 else np.ones(1, np.float32),
            blur_sigma=float(rng.uniform(0.3, 0.7)) if rng.random() < 0.3 else 0.0,  # the entry's faint tail must survive
            noise_sigma=float(rng.uniform(0.005, 0.04)) if rng.random() < 0.5 else 0.0,
        )

    def tone(self, x: np.ndarray, mean: float) -> np.ndarray:
        """Gamma, contrast about ``mean`` (the whole image's, after gamma), brightness, gains."""
        x = (x - np.float32(mean)) * np.float32(self.contrast) + np.float32(mean + self.brightness)
        return x * self.gains if x.ndim == 3 else x

    def apply(self, x: np.ndarray, mean: float, rng: np.random.Generator) -> np.ndarray:
        x = self.tone(x, mean)
        if self.blur_sigma > 0:
            x = cv2.GaussianBlur(x, (0, 0), self.blur_sigma)
        if self.noise_sigma > 0:
            x = x + rng.standard_normal(x.shape, dtype=np.float32) * np.float32(self.noise_sigma)
        return np.clip(x, 0, 1)


def _gamma(image_u8: np.ndarray, gamma: float) -> np.ndarray:
    lut = np.power(np.arange(256, dtype=np.float32) / 255.0, np.float32(gamma))
    return lut[image_u8]


def crop_window(tips: np.ndarray, crop: tuple[int, int], rng: np.random.Generator, tip_fraction: float,
                negatives: np.ndarray | None = None, negative_fraction: float = 0.0) -> tuple[int, int]:
    """The top-left corner of a ``crop`` (width, height) window in a 640x480 image: around a
    random tip (at least 8 px inside) with probability ``tip_fraction``, around a random hard
    negative with probability ``negative_fraction``, else anywhere."""
    w, h = crop
    max_x, max_y = INPUT_SIZE[0] - w, INPUT_SIZE[1] - h
    draw = rng.random()
    around = tips if draw < tip_fraction else negatives if draw < tip_fraction + negative_fraction else None
    if around is not None and len(around):
        x, y = around[rng.integers(len(around))]
        lo_x, hi_x = max(0, int(np.ceil(x + 8 - w))), min(max_x, int(np.floor(x - 8)))
        lo_y, hi_y = max(0, int(np.ceil(y + 8 - h))), min(max_y, int(np.floor(y - 8)))
        if lo_x <= hi_x and lo_y <= hi_y:
            return int(rng.integers(lo_x, hi_x + 1)), int(rng.integers(lo_y, hi_y + 1))
    return int(rng.integers(0, max_x + 1)), int(rng.integers(0, max_y + 1))


def _rectified(image: np.ndarray, tips: np.ndarray, negatives: np.ndarray, calibration: Path,
               view: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The image rectified as the pipeline does, cut to the box the detector looks at
    (`content_window`), and its points mapped into it."""
    from suturekit.framework.calibration import load_calibration
    from suturekit.framework.stereo import Rectification

    rect = Rectification.from_calibration(load_calibration(calibration), image_size=(image.shape[1], image.shape[0]))
    # cut to the valid pixels' box, as the detector does (`content_window`)
    x0, y0, x1, y1 = content_window(rect.valid_mask(view, margin=0))
    mapped = [rect.to_rect(p, view) - (x0, y0) if len(p) else p for p in (tips, negatives)]
    return rect.rectify_image(image, view)[y0:y1, x0:x1], mapped[0], mapped[1]


def augment(
    image: np.ndarray, tips: np.ndarray, rng: np.random.Generator, crop: tuple[int, int] | None = None,
    tip_fraction: float = 0.6, negatives: np.ndarray | None = None, negative_fraction: float = 0.0,
) -> tuple[np.ndarray, np.ndarray, tuple[float, float]]:
    """A randomly perturbed copy of a 640x480 uint8 image (or a ``crop`` (width, height) window
    of it, see `crop_window`) and its tips (M, 2) in that copy's pixels.

    Geometry: flips, rotation up to 10 degrees, scale 0.7-1.2, shifts up to 32 px (borders
    black, grey or the edge pixels repeated, as rectified images show them); tips that leave the
    copy are dropped.
    Photometry (`Photometry`): gamma, contrast, brightness, per-channel gain, blur, noise.
    Returns the copy as float32 in [0, 1], the tips, and the (mean, deviation) of the whole
    augmented image for `standardize` (estimated on every 16th pixel when cropping, to save time).
    """
    h, w = image.shape[:2]
    tips = np.asarray(tips, np.float64).reshape(-1, 2)
    affine = np.array([[1, 0, 0], [0, 1, 0]], np.float64)
    warped = rng.random() < 0.85
    if warped:
        angle, scale = rng.uniform(-10, 10), float(np.exp(rng.uniform(np.log(0.7), np.log(1.2))))
        centre = (w / 2 - 0.5 + rng.uniform(-32, 32), h / 2 - 0.5 + rng.uniform(-32, 32))
        affine = cv2.getRotationMatrix2D(centre, angle, scale)
        affine[:, 2] += np.array([w / 2 - 0.5, h / 2 - 0.5]) - np.array(centre)
        if rng.random() < 0.5:  # horizontal flip
            affine = np.array([[-1, 0, w - 1], [0, 1, 0]], np.float64) @ np.vstack([affine, [0, 0, 1]])
        if rng.random() < 0.5:  # vertical flip
            affine = np.array([[1, 0, 0], [0, -1, h - 1]], np.float64) @ np.vstack([affine, [0, 0, 1]])
    tips = tips @ affine[:, :2].T + affine[:, 2]
    tips = tips[(tips[:, 0] >= 0) & (tips[:, 0] <= w - 1) & (tips[:, 1] >= 0) & (tips[:, 1] <= h - 1)]
    negatives = np.asarray(negatives if negatives is not None else np.zeros((0, 2)), np.float64).reshape(-1, 2)
    negatives = negatives @ affine[:, :2].T + affine[:, 2]
    look = Photometry.draw(rng, image.shape[2] if image.ndim == 3 else 1)
    border_draw = rng.random()
    border = cv2.BORDER_REPLICATE if border_draw < 0.35 else cv2.BORDER_CONSTANT
    fill = 0.0 if border_draw < 0.7 else float(np.median(image[::8, ::8]))
    out_w, out_h = crop if crop is not None else (w, h)
    x0, y0 = crop_window(tips, crop, rng, tip_fraction, negatives, negative_fraction) if crop is not None else (0, 0)
    if warped:
        shifted = affine.copy()
        shifted[:, 2] -= (x0, y0)
        patch = cv2.warpAffine(image, shifted, (out_w, out_h), flags=cv2.INTER_LINEAR, borderMode=border,
                               borderValue=(fill, fill, fill))
    else:
        patch = image[y0: y0 + out_h, x0: x0 + out_w]
    tips = tips - (x0, y0)
    tips = tips[(tips[:, 0] >= 0) & (tips[:, 0] <= out_w - 1) & (tips[:, 1] >= 0) & (tips[:, 1] <= out_h - 1)]
    if crop is None:
        toned = _gamma(patch, look.gamma)
        x = look.apply(toned, float(toned.mean()), rng)
        return x, tips, (float(x.mean()), float(x.std()))
    # The whole image's statistics from every 16th pixel (warped alike: black borders count).
    small = np.ascontiguousarray(image[1::4, 1::4])
    if warped:
        quarter = affine.copy()
        quarter[:, 2] = (affine[:, :2] @ np.ones(2) + affine[:, 2] - 1) / 4
        small = cv2.warpAffine(small, quarter, (small.shape[1], small.shape[0]), flags=cv2.INTER_NEAREST,
                               borderMode=border, borderValue=(fill, fill, fill))
    small = _gamma(small, look.gamma)
    mean = float(small.mean())
    small = np.clip(look.tone(small, mean), 0, 1)
    x = look.apply(_gamma(patch, look.gamma), mean, rng)
    return x, tips, (float(small.mean()), float(np.sqrt(small.var() + look.noise_sigma ** 2)))


# ------------------------------------------------------------------------------ Hungarian loss
@dataclass(frozen=True)
class LossWeights:
    """Weights of eq. 1: ν on the L1 position term, the ordering hinge, and how far (in cells,
    Chebyshev distance from a cell's centre) a tip may lie to be a cell's ground truth."""

    position: float = 1.0
    coarse: float = 0.5  # weight of the same terms on the decoder's own outputs, before rezoom
    ordering: float = 0.1
    assign_margin: float = 0.75


def cell_truths(tips: np.ndarray, margin: float, grid: tuple[int, int] = GRID_SHAPE) -> dict[tuple[int, int], np.ndarray]:
    """For one image: {(row, col): (G, 2) offsets of the tips near that cell from its centre,
    in cell units} for every cell of the ``grid`` (rows, cols) with a tip within ``margin``
    cells (Chebyshev)."""
    rows, cols = grid
    out: dict[tuple[int, int], list[np.ndarray]] = {}
    for tip in np.asarray(tips, np.float64).reshape(-1, 2):
        u = (tip + 0.5) / CELL_PX  # in cell units, cell c spans [c, c + 1)
        for r in range(max(0, math.ceil(u[1] - 0.5 - margin)), min(rows, math.floor(u[1] - 0.5 + margin) + 1)):
            for c in range(max(0, math.ceil(u[0] - 0.5 - margin)), min(cols, math.floor(u[0] - 0.5 + margin) + 1)):
                out.setdefault((r, c), []).append(u - (c + 0.5, r + 0.5))
    return {key: np.array(value) for key, value in out.items()}


def unit_box_iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """IoU of the label boxes (one cell wide: 32 px at 640x480) centred at offsets a (G, 2) and
    b (K, 2), as (G, K)."""
    d = np.abs(a[:, None, :] - b[None, :, :])
    inter = np.prod(np.clip(1.0 - d, 0, None), axis=2)
    return inter / (2.0 - inter)


def match_cell(truth: np.ndarray, predicted: np.ndarray) -> list[tuple[int, int]]:
    """Eq. 1's bipartite matching f between a cell's truths (G, 2) and its K predictions (K, 2).

    The cost Δ is Stewart et al.'s lexicographic one: first whether the boxes overlap (IoU >=
    0.5), then the prediction's rank (earlier steps are preferred, so the LSTM learns to give
    tips first and in falling confidence), then the L1 distance. Returns (truth, step) pairs.
    """
    iou = unit_box_iou(truth, predicted)
    rank = np.arange(predicted.shape[0])[None, :]
    l1 = np.abs(truth[:, None, :] - predicted[None, :, :]).sum(axis=2)
    cost = 1e4 * (iou < 0.5) + 1e2 * rank + np.minimum(l1, 99.0)
    rows, cols = linear_sum_assignment(cost)
    return list(zip(rows.tolist(), cols.tolist()))


def hungarian_loss(
    logits: torch.Tensor, offsets: torch.Tensor, tips: Sequence[np.ndarray], weights: LossWeights = LossWeights(),
    coarse: torch.Tensor | None = None, coarse_logits: torch.Tensor | None = None,
) -> tuple[torch.Tensor, dict[str, float]]:
    """The Hungarian loss (eq. 1) of a batch, averaged over images.

    ``logits`` (B, K, 15, 20) and ``offsets`` (B, K, 15, 20, 2) are the model's outputs, ``tips``
    each image's tips (M, 2) at 640x480. For each cell its truths (`cell_truths`) are matched to
    its K predictions (`match_cell`); then

        L = ν Σ_i |B_pos^i - B~_pos^f(i)|_1  +  Σ_j l_c(B~^j, y_j)  +  λ Σ_j max(0, c_{j+1} - c_j)

    with l_c the binary cross-entropy of every prediction's confidence against y_j (1 where
    matched, else 0 - cells without a tip teach "no box"). Δ of eq. 1 is the matching cost; it is
    constant in the weights (no gradient), so its trainable counterpart here is the last term,
    which asks the confidences along a cell's sequence to fall. With ``coarse`` (the positions
    before the rezoom step) and ``coarse_logits`` (the LSTM's own confidences), their L1 and
    cross-entropy terms are added with weight ``weights.coarse``.
    """
    batch, steps = logits.shape[:2]
    grid = tuple(logits.shape[2:])
    detached = offsets.detach().cpu().numpy()
    matched: list[tuple[int, int, int, int]] = []  # (image, step, row, col)
    targets: list[np.ndarray] = []
    for b, image_tips in enumerate(tips):
        for (r, c), truth in cell_truths(image_tips, weights.assign_margin, grid).items():
            for g, k in match_cell(truth, detached[b, :, r, c]):
                matched.append((b, k, r, c))
                targets.append(truth[g])
    labels = torch.zeros_like(logits)
    index = tuple(torch.tensor(column, dtype=torch.long) for column in zip(*matched)) if matched else None
    if index is not None:
        labels[index] = 1.0
    confidence_loss = torch.nn.functional.binary_cross_entropy_with_logits(logits, labels, reduction="sum")
    coarse_confidence_loss = (torch.nn.functional.binary_cross_entropy_with_logits(coarse_logits, labels, reduction="sum")
                              if coarse_logits is not None else logits.sum() * 0.0)
    coarse_loss = offsets.sum() * 0.0
    if index is not None:
        target = torch.as_tensor(np.array(targets), dtype=offsets.dtype)
        position_loss = (offsets[index] - target).abs().sum()
        if coarse is not None:
            coarse_loss = (coarse[index] - target).abs().sum()
    else:
        position_loss = offsets.sum() * 0.0
    probability = torch.sigmoid(logits)
    ordering_loss = torch.relu(probability[:, 1:] - probability[:, :-1]).sum() if steps > 1 else logits.sum() * 0.0
    total = (weights.position * (position_loss + weights.coarse * coarse_loss) + confidence_loss
             + weights.coarse * coarse_confidence_loss + weights.ordering * ordering_loss) / batch
    parts = {
        "position": position_loss.item() / batch,
        "coarse": coarse_loss.item() / batch,
        "confidence": confidence_loss.item() / batch,
        "ordering": ordering_loss.item() / batch,
        "matched": len(targets) / batch,
    }
    return total, parts


# ---------------------------------------------------------------------------------- the loop
@dataclass
class TrainConfig:
    """Everything a training run depends on (stored in checkpoints and the model's metadata)."""

    epochs: int = 14
    seed: int = 0
    batch_size: int = 8
    lr: float = 1e-3  # RMSprop, as the paper
    min_lr_fraction: float = 0.02  # cosine decay down to this fraction of lr
    warmup_steps: int = 200
    channels: int = 3  # BGR; 1 for grey
    features: int = 96
    hidden: int = 64
    steps: int = 3
    crop: tuple[int, int] | None = (256, 192)  # train on crops this big (multiples of 32) ...
    full_epochs: int = 1  # ... except in the last epochs, on whole images
    tip_crop_fraction: float = 0.5  # share of crops placed to contain a tip
    negative_crop_fraction: float = 0.3  # share placed to contain a hard negative (the thread's entry)
    init: str | None = None  # start from this checkpoint's weights (fine-tuning), not from random ones
    weights: LossWeights = field(default_factory=LossWeights)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> TrainConfig:
        data = dict(data)
        data["weights"] = LossWeights(**data.get("weights", {}))
        if data.get("crop") is not None:
            data["crop"] = tuple(data["crop"])
        return cls(**data)


def build_model(config: TrainConfig) -> TipNet:
    torch.manual_seed(config.seed)
    return TipNet(config.channels, config.features, config.hidden, config.steps)


def learning_rate(config: TrainConfig, step: int, total: int) -> float:
    """Linear warm-up (RMSprop's first steps are large), then cosine decay to min_lr_fraction."""
    warm = min(1.0, (step + 1) / max(1, config.warmup_steps))
    t = min(1.0, step / max(1, total))
    return config.lr * warm * (config.min_lr_fraction + (1 - config.min_lr_fraction) * 0.5 * (1 + math.cos(math.pi * t)))


def make_batch(data: TipImages, indices: Sequence[int], seed: int, epoch: int, augmented: bool = True,
               crop: tuple[int, int] | None = None, tip_fraction: float = 0.6,
               negative_fraction: float = 0.0) -> tuple[torch.Tensor, list[np.ndarray]]:
    """Standardised images (B, C, H, W) and their tips, augmented (`augment`) and cut to
    ``crop`` windows when asked. Image i of epoch e draws from ``default_rng([seed, e, i])``."""
    images, tips = [], []
    for i in indices:
        if augmented:
            negatives = data.negatives[i] if data.negatives is not None else None
            x, t, (mean, std) = augment(data.images[i], data.tips[i], np.random.default_rng([seed, epoch, int(i)]), crop,
                                        tip_fraction, negatives, negative_fraction)
            images.append(standardize(x, mean, std))
        else:
            images.append(standardize(data.images[i].astype(np.float32) / 255.0))
            t = data.tips[i]
        tips.append(t)
    return torch.from_numpy(np.stack(images)), tips


def save_checkpoint(path: Path, net: TipNet, optimizer: torch.optim.Optimizer, epoch: int, config: TrainConfig,
                    extra: dict[str, Any]) -> None:
    """Model, optimizer, the epochs done, the config and every RNG state, written atomically."""
    path.parent.mkdir(parents=True, exist_ok=True)
    state = {
        "format": "suturekit.lstm-checkpoint/1",
        "model": net.state_dict(),
        "optimizer": optimizer.state_dict(),
        "epoch": epoch,
        "config": config.to_dict(),
        "torch_rng": torch.get_rng_state(),
        "numpy_rng": np.random.get_state(),
        "extra": extra,
    }
    tmp = path.with_name(path.name + ".tmp")
    torch.save(state, tmp)
    os.replace(tmp, path)


def load_checkpoint(path: Path) -> dict[str, Any]:
    if not path.is_file():
        raise UsageError(f"{path}: checkpoint not found")
    try:
        state = torch.load(path, map_location="cpu", weights_only=False)
    except Exception as exc:  # noqa: BLE001 - torch raises many types for a bad file
        raise UsageError(f"{path}: not a checkpoint torch can read ({str(exc).splitlines()[0][:200]})") from None
    if not isinstance(state, dict) or state.get("format") != "suturekit.lstm-checkpoint/1":
        raise UsageError(f"{path}: not a suturekit LSTM tip-detector checkpoint")
    return state


def train(
    data: TipImages,
    config: TrainConfig,
    *,
    checkpoint: Path | None = None,
    resume: Path | None = None,
    progress: bool = True,
    on_epoch: Callable[[int, TipNet, dict[str, float]], None] | None = None,
    until_epoch: int | None = None,
) -> tuple[TipNet, dict[str, Any]]:
    """Train a `TipNet` on ``data`` with RMSprop; returns the model (eval mode) and a history.

    ``checkpoint`` is written after every epoch; ``resume`` continues from one (its config wins
    over ``config``, except the number of epochs, which may be raised). ``until_epoch`` stops
    after that epoch, as an interruption would (the schedule still spans ``config.epochs``).
    """
    start_epoch = 0
    history: list[dict[str, float]] = []
    if resume is not None:
        state = load_checkpoint(resume)
        epochs = config.epochs
        config = TrainConfig.from_dict(state["config"])
        config.epochs = max(epochs, state["epoch"])
    net = build_model(config).to(memory_format=torch.channels_last)
    if resume is None and config.init is not None:
        net.load_state_dict(load_checkpoint(Path(config.init))["model"])
    optimizer = torch.optim.RMSprop(net.parameters(), lr=config.lr, alpha=0.99, eps=1e-6)
    if resume is not None:
        net.load_state_dict(state["model"])
        optimizer.load_state_dict(state["optimizer"])
        torch.set_rng_state(state["torch_rng"])
        np.random.set_state(state["numpy_rng"])
        start_epoch = int(state["epoch"])
        history = list(state.get("extra", {}).get("history", []))
    per_epoch = max(1, math.ceil(len(data) / config.batch_size))
    total = per_epoch * config.epochs
    last = config.epochs if until_epoch is None else min(config.epochs, until_epoch)
    prefetcher = ThreadPoolExecutor(max_workers=1)
    for epoch in range(start_epoch, last):
        net.train()
        order = np.random.default_rng([config.seed, epoch]).permutation(len(data))
        batches = [order[i: i + config.batch_size] for i in range(0, len(order), config.batch_size)]
        sums = {"loss": 0.0, "position": 0.0, "coarse": 0.0, "confidence": 0.0, "ordering": 0.0}
        t0 = time.perf_counter()
        bar: Any = batches
        if progress:
            from tqdm import tqdm

            bar = tqdm(batches, desc=f"epoch {epoch + 1}/{config.epochs}", unit="batch", leave=True)
        cropped = config.crop is not None and epoch < config.epochs - config.full_epochs

        def prepare(indices: np.ndarray, epoch: int = epoch, cropped: bool = cropped) -> tuple[torch.Tensor, list[np.ndarray]]:
            return make_batch(data, indices, config.seed, epoch, crop=config.crop if cropped else None,
                              tip_fraction=config.tip_crop_fraction, negative_fraction=config.negative_crop_fraction)

        # The next batch is augmented on a second thread while this one trains (OpenCV and
        # numpy release the GIL); each batch's randomness depends on (seed, epoch, image) only.
        pending = prefetcher.submit(prepare, batches[0])
        for b, indices in enumerate(bar):
            step = epoch * per_epoch + b
            for group in optimizer.param_groups:
                group["lr"] = learning_rate(config, step, total)
            images, tips = pending.result()
            images = images.contiguous(memory_format=torch.channels_last)  # faster convolutions on CPU
            if b + 1 < len(batches):
                pending = prefetcher.submit(prepare, batches[b + 1])
            logits, offsets, coarse_logits, coarse = net(images)
            loss, parts = hungarian_loss(logits, offsets, tips, config.weights, coarse, coarse_logits)
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            torch.nn.utils.clip_grad_norm_(net.parameters(), 10.0)
            optimizer.step()
            sums["loss"] += loss.item()
            for key in ("position", "coarse", "confidence", "ordering"):
                sums[key] += parts[key]
            if progress:
                bar.set_postfix(loss=f"{sums['loss'] / (b + 1):.3f}", pos=f"{sums['position'] / (b + 1):.3f}")
        record = {key: value / len(batches) for key, value in sums.items()}
        record.update(epoch=epoch + 1, seconds=time.perf_counter() - t0)
        history.append(record)
        if on_epoch is not None:
            on_epoch(epoch + 1, net, record)
        if checkpoint is not None:
            save_checkpoint(checkpoint, net, optimizer, epoch + 1, config, {"history": history})
    prefetcher.shutdown()
    net.eval()
    return net, {"config": config.to_dict(), "history": history}


# ------------------------------------------------------------------------------------ export
def export_onnx(net: TipNet, path: str | os.PathLike, metadata: dict[str, Any] | None = None) -> Path:
    """Write the model as ONNX (opset 17): input ``image`` (B, C, 480, 640), outputs
    ``confidence`` (B, K, 15, 20) and ``position`` (B, K, 15, 20, 2) in 640x480 pixels; the K LSTM
    steps are unrolled. ``metadata`` goes into the file's metadata_props."""
    import warnings


    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    wrapper = ExportedTipNet(net).eval()
    dummy = torch.zeros(1, net.config["in_channels"], INPUT_SIZE[1], INPUT_SIZE[0])
    tmp = path.with_name(path.name + ".tmp")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        torch.onnx.export(
            wrapper, (dummy,), str(tmp), opset_version=OPSET, input_names=["image"], output_names=["confidence", "position"],
            dynamic_axes={"image": {0: "batch"}, "confidence": {0: "batch"}, "position": {0: "batch"}}, dynamo=False,
        )
    meta = {"format": MODEL_FORMAT, "input.squash": str(SQUASH), **{k: str(v) for k, v in (metadata or {}).items()}}
    meta.update({f"model.{k}": str(v) for k, v in net.config.items()})
    return finish_onnx(tmp, path, meta)


def finish_onnx(tmp: Path, path: Path, metadata: dict[str, str]) -> Path:
    """Write ``metadata`` (sorted) into the exported ONNX file ``tmp``, then move it onto ``path``
    in one step (no half-written model is ever left at ``path``)."""
    import onnx

    model = onnx.load(str(tmp))
    for key, value in sorted(metadata.items()):
        entry = model.metadata_props.add()
        entry.key, entry.value = key, value
    model.producer_name = "suturekit"
    onnx.save(model, str(tmp))
    os.replace(tmp, path)
    return path


def predict_batch(net: TipNet, images: torch.Tensor) -> tuple[np.ndarray, np.ndarray]:
    """Confidences (B, K, 15, 20) and positions (B, K, 15, 20, 2) at 640x480, as the ONNX gives."""
    with torch.no_grad():
        confidence, position = ExportedTipNet(net).eval()(images)
    return confidence.numpy(), position.numpy()


def predict_images(net: TipNet, data: TipImages, batch_size: int = 16) -> list[tuple[np.ndarray, np.ndarray]]:
    """The raw outputs (confidence, position) of the torch model on every unaugmented image."""
    net.eval()
    raw = []
    for start in range(0, len(data), batch_size):
        indices = range(start, min(len(data), start + batch_size))
        images, _ = make_batch(data, indices, 0, 0, augmented=False)
        confidence, position = predict_batch(net, images)
        raw += list(zip(confidence, position))
    return raw


def score_predictions(raw: list[tuple[np.ndarray, np.ndarray]], data: TipImages, threshold: float = 0.5,
                      nms_radius_px: float = 16.0) -> dict[str, Any]:
    """Detection scores (`suturekit.framework.detection.detection_scores`) of raw outputs,
    decoded as the plugin does, in the images' original pixels, per group and overall."""
    from suturekit.framework.detection import detection_scores

    from .lstm import decode_cells, from_input_pixels, suppress_nearby

    predictions, truths = [], []
    for (confidence, position), tips, size in zip(raw, data.tips, data.sizes):
        cand = suppress_nearby(decode_cells(confidence, position, threshold), nms_radius_px)
        cand[:, :2] = from_input_pixels(cand[:, :2], size)
        predictions.append(cand)
        truths.append(from_input_pixels(tips, size))
    out: dict[str, Any] = {}
    for group in sorted(set(data.groups)) + ["overall"]:
        idx = [i for i, g in enumerate(data.groups) if g == group or group == "overall"]
        scores = detection_scores([predictions[i] for i in idx], [truths[i] for i in idx], image_sizes=[data.sizes[i] for i in idx])
        scores.pop("tip_errors_px")
        out[group] = scores
    return out


def score_images(net: TipNet, data: TipImages, threshold: float = 0.5, nms_radius_px: float = 16.0) -> dict[str, Any]:
    """`score_predictions` of the torch model on ``data``."""
    return score_predictions(predict_images(net, data), data, threshold, nms_radius_px)


def choose_threshold(raw: list[tuple[np.ndarray, np.ndarray]], data: TipImages,
                     candidates: Sequence[float] = tuple(np.round(np.arange(0.3, 0.951, 0.05), 2))) -> tuple[float, dict[str, Any]]:
    """The confidence threshold with the best overall F1 on ``data`` (ties: the one nearest 0.5)."""
    best = None
    for threshold in candidates:
        scores = score_predictions(raw, data, float(threshold))
        key = (round(scores["overall"]["f1"], 6), -abs(float(threshold) - 0.5))
        if best is None or key > best[0]:
            best = (key, float(threshold), scores)
    assert best is not None
    return best[1], best[2]


def train_from_folder(
    data_dir: str | os.PathLike,
    out: str | os.PathLike,
    config: TrainConfig,
    *,
    resume: str | os.PathLike | None = None,
    checkpoint: str | os.PathLike | None = None,
    val_dir: str | os.PathLike | None = None,
    threads: int = 1,
    rectified: bool = True,
    progress: bool = True,
    log: Callable[[str], None] = print,
) -> dict[str, Any]:
    """`suturekit train`'s work: read the labelled images (scene views also rectified, unless
    ``rectified`` is False), train, checkpoint, export; with ``val_dir``, choose the confidence
    threshold on it."""
    torch.set_num_threads(int(threads))
    out = Path(out)
    checkpoint = Path(checkpoint) if checkpoint is not None else out.with_suffix(".ckpt")
    if resume is not None:
        config.channels = TrainConfig.from_dict(load_checkpoint(Path(resume))["config"]).channels
    labelled = find_labelled_images(data_dir, rectified=rectified)
    t0 = time.perf_counter()
    data = load_tip_images(labelled, config.channels, progress=progress)
    log(f"{len(data)} images from {data_dir} ({sum(len(t) for t in data.tips)} tips) loaded in {time.perf_counter() - t0:.0f} s")
    val = load_tip_images(find_labelled_images(val_dir, rectified=rectified), config.channels) if val_dir is not None else None

    def on_epoch(epoch: int, net: TipNet, record: dict[str, float]) -> None:
        line = f"epoch {epoch}: loss {record['loss']:.4f} (position {record['position']:.4f}, confidence {record['confidence']:.4f}) in {record['seconds']:.0f} s"
        if val is not None and (epoch % VAL_EVERY == 0 or epoch == config.epochs):
            scores = score_images(net, val)["overall"]
            record.update(val_f1=scores["f1"], val_tip_error_px=scores["median_tip_error_px"])
            line += f"; val F1 {100 * scores['f1']:.2f} %, median tip error {scores['median_tip_error_px']:.2f} px"
        log(line)

    t0 = time.perf_counter()
    net, result = train(data, config, checkpoint=checkpoint, resume=Path(resume) if resume else None, progress=progress, on_epoch=on_epoch)
    seconds = time.perf_counter() - t0
    metadata: dict[str, Any] = {"seed": config.seed, "epochs": config.epochs, "images": len(data), "train_seconds": f"{seconds:.0f}"}
    if val is not None:
        threshold, scores = choose_threshold(predict_images(net, val), val)
        metadata.update(threshold=threshold, val_f1=f"{scores['overall']['f1']:.4f}")
        result.update(threshold=threshold, val=scores)
        log(f"threshold {threshold:.2f} (best F1 on --val: {100 * scores['overall']['f1']:.2f} %)")
    export_onnx(net, out, metadata)
    result.update(out=str(out), checkpoint=str(checkpoint), seconds=seconds, images=len(data))
    log(f"model {out} ({out.stat().st_size / 1e6:.2f} MB) after {seconds / 60:.1f} min; checkpoint {checkpoint}")
    return result
