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
from .lstm import CELL_PX, GRID_SHAPE, INPUT_SIZE, MODEL_FORMAT, image_to_float, resize_to_input, standardize, to_input_pixels
from .model import ExportedTipNet, TipNet

OPSET = 17


# ------------------------------------------------------------------------------------------ data
@dataclass
class TipImages:
    """Images resized to 640x480 as uint8 (N, 480, 640[, 3]), their tips at 640x480, the
    original sizes and groups."""

    images: np.ndarray
    tips: list[np.ndarray]
    sizes: list[tuple[int, int]]
    groups: list[str]

    def __len__(self) -> int:
        return len(self.images)


def load_tip_images(labelled: Sequence[LabelledImage], channels: int = 1, progress: bool = False) -> TipImages:
    """Read, convert (grey or BGR) and resize every image once; tips go to 640x480 pixels."""
    shape = (len(labelled), INPUT_SIZE[1], INPUT_SIZE[0]) + ((3,) if channels == 3 else ())
    images = np.empty(shape, np.uint8)
    tips, sizes = [], []
    items: Any = labelled
    if progress:
        from tqdm import tqdm

        items = tqdm(labelled, desc="load", unit="img", leave=False)
    for i, item in enumerate(items):
        raw = load_image(item.path, "training")
        size = (raw.shape[1], raw.shape[0])
        small = resize_to_input(image_to_float(raw, channels))
        images[i] = np.clip(small * 255.0 + 0.5, 0, 255).astype(np.uint8)
        tips.append(to_input_pixels(item.tips, size))
        sizes.append(size)
    return TipImages(images, tips, sizes, [item.group for item in labelled])


def augment(image: np.ndarray, tips: np.ndarray, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """A randomly perturbed copy of a 640x480 uint8 image and its tips (M, 2).

    Geometry: flips, rotation up to 10 degrees, scale 0.85-1.15, shifts up to 32 px (borders
    filled black, as rectified images are, or grey); tips that leave the image are dropped.
    Photometry: gamma, contrast, brightness, per-channel gain, blur and Gaussian noise.
    Returns float32 in [0, 1].
    """
    h, w = image.shape[:2]
    tips = np.asarray(tips, np.float64).reshape(-1, 2)
    if rng.random() < 0.85:
        angle = rng.uniform(-10, 10)
        scale = rng.uniform(0.85, 1.15)
        centre = (w / 2 - 0.5 + rng.uniform(-32, 32), h / 2 - 0.5 + rng.uniform(-32, 32))
        affine = cv2.getRotationMatrix2D(centre, angle, scale)
        affine[:, 2] += np.array([w / 2 - 0.5, h / 2 - 0.5]) - np.array(centre)
        if rng.random() < 0.5:  # horizontal flip
            affine = np.array([[-1, 0, w - 1], [0, 1, 0]], np.float64) @ np.vstack([affine, [0, 0, 1]])
        if rng.random() < 0.5:  # vertical flip
            affine = np.array([[1, 0, 0], [0, -1, h - 1]], np.float64) @ np.vstack([affine, [0, 0, 1]])
        fill = 0.0 if rng.random() < 0.5 else float(np.median(image))
        image = cv2.warpAffine(image, affine, (w, h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                               borderValue=(fill, fill, fill))
        tips = tips @ affine[:, :2].T + affine[:, 2]
        inside = (tips[:, 0] >= 0) & (tips[:, 0] <= w - 1) & (tips[:, 1] >= 0) & (tips[:, 1] <= h - 1)
        tips = tips[inside]
    x = image.astype(np.float32) / 255.0
    x = np.power(x, np.float32(rng.uniform(0.6, 1.6)))
    x = (x - x.mean()) * np.float32(rng.uniform(0.6, 1.4)) + x.mean() + np.float32(rng.uniform(-0.15, 0.15))
    if x.ndim == 3:
        x = x * rng.uniform(0.8, 1.2, size=3).astype(np.float32)
    if rng.random() < 0.3:
        x = cv2.GaussianBlur(x, (0, 0), rng.uniform(0.3, 1.2))
    if rng.random() < 0.5:
        x = x + rng.normal(0, rng.uniform(0.005, 0.04), size=x.shape).astype(np.float32)
    return np.clip(x, 0, 1), tips


# ------------------------------------------------------------------------------ Hungarian loss
@dataclass(frozen=True)
class LossWeights:
    """Weights of eq. 1: ν on the L1 position term, the ordering hinge, and how far (in cells,
    Chebyshev distance from a cell's centre) a tip may lie to be a cell's ground truth."""

    position: float = 1.0
    ordering: float = 0.1
    assign_margin: float = 0.75


def cell_truths(tips: np.ndarray, margin: float) -> dict[tuple[int, int], np.ndarray]:
    """For one image: {(row, col): (G, 2) offsets of the tips near that cell from its centre,
    in cell units} for every cell with a tip within ``margin`` cells (Chebyshev)."""
    rows, cols = GRID_SHAPE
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
    logits: torch.Tensor, offsets: torch.Tensor, tips: Sequence[np.ndarray], weights: LossWeights = LossWeights()
) -> tuple[torch.Tensor, dict[str, float]]:
    """The Hungarian loss (eq. 1) of a batch, averaged over images.

    ``logits`` (B, K, 15, 20) and ``offsets`` (B, K, 15, 20, 2) are the model's outputs, ``tips``
    each image's tips (M, 2) at 640x480. For each cell its truths (`cell_truths`) are matched to
    its K predictions (`match_cell`); then

        L = ν Σ_i |B_pos^i - B~_pos^f(i)|_1  +  Σ_j l_c(B~^j, y_j)  +  λ Σ_j max(0, c_{j+1} - c_j)

    with l_c the binary cross-entropy of every prediction's confidence against y_j (1 where
    matched, else 0 - cells without a tip teach "no box"). Δ of eq. 1 is the matching cost; it is
    constant in the weights (no gradient), so its trainable counterpart here is the last term,
    which asks the confidences along a cell's sequence to fall.
    """
    batch, steps = logits.shape[:2]
    detached = offsets.detach().cpu().numpy()
    matched: list[tuple[int, int, int, int]] = []  # (image, step, row, col)
    targets: list[np.ndarray] = []
    for b, image_tips in enumerate(tips):
        for (r, c), truth in cell_truths(image_tips, weights.assign_margin).items():
            for g, k in match_cell(truth, detached[b, :, r, c]):
                matched.append((b, k, r, c))
                targets.append(truth[g])
    labels = torch.zeros_like(logits)
    index = tuple(torch.tensor(column, dtype=torch.long) for column in zip(*matched)) if matched else None
    if index is not None:
        labels[index] = 1.0
    confidence_loss = torch.nn.functional.binary_cross_entropy_with_logits(logits, labels, reduction="sum")
    if index is not None:
        predicted = offsets[index]
        position_loss = (predicted - torch.as_tensor(np.array(targets), dtype=offsets.dtype)).abs().sum()
    else:
        position_loss = offsets.sum() * 0.0
    probability = torch.sigmoid(logits)
    ordering_loss = torch.relu(probability[:, 1:] - probability[:, :-1]).sum() if steps > 1 else logits.sum() * 0.0
    total = (weights.position * position_loss + confidence_loss + weights.ordering * ordering_loss) / batch
    parts = {
        "position": position_loss.item() / batch,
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
    weights: LossWeights = field(default_factory=LossWeights)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> TrainConfig:
        data = dict(data)
        data["weights"] = LossWeights(**data.get("weights", {}))
        return cls(**data)


def build_model(config: TrainConfig) -> TipNet:
    torch.manual_seed(config.seed)
    return TipNet(config.channels, config.features, config.hidden, config.steps)


def learning_rate(config: TrainConfig, step: int, total: int) -> float:
    """Linear warm-up (RMSprop's first steps are large), then cosine decay to min_lr_fraction."""
    warm = min(1.0, (step + 1) / max(1, config.warmup_steps))
    t = min(1.0, step / max(1, total))
    return config.lr * warm * (config.min_lr_fraction + (1 - config.min_lr_fraction) * 0.5 * (1 + math.cos(math.pi * t)))


def make_batch(data: TipImages, indices: Sequence[int], seed: int, epoch: int, augmented: bool = True) -> tuple[torch.Tensor, list[np.ndarray]]:
    images, tips = [], []
    for i in indices:
        if augmented:
            x, t = augment(data.images[i], data.tips[i], np.random.default_rng([seed, epoch, int(i)]))
        else:
            x, t = data.images[i].astype(np.float32) / 255.0, data.tips[i]
        images.append(standardize(x))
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
    except Exception as exc:  # torch raises many types for a bad file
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
    net = build_model(config)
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
    for epoch in range(start_epoch, last):
        net.train()
        order = np.random.default_rng([config.seed, epoch]).permutation(len(data))
        batches = [order[i: i + config.batch_size] for i in range(0, len(order), config.batch_size)]
        sums = {"loss": 0.0, "position": 0.0, "confidence": 0.0, "ordering": 0.0}
        t0 = time.perf_counter()
        bar: Any = batches
        if progress:
            from tqdm import tqdm

            bar = tqdm(batches, desc=f"epoch {epoch + 1}/{config.epochs}", unit="batch", leave=True)
        for b, indices in enumerate(bar):
            step = epoch * per_epoch + b
            for group in optimizer.param_groups:
                group["lr"] = learning_rate(config, step, total)
            images, tips = make_batch(data, indices, config.seed, epoch)
            logits, offsets = net(images)
            loss, parts = hungarian_loss(logits, offsets, tips, config.weights)
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            torch.nn.utils.clip_grad_norm_(net.parameters(), 10.0)
            optimizer.step()
            sums["loss"] += loss.item()
            for key in ("position", "confidence", "ordering"):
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
    net.eval()
    return net, {"config": config.to_dict(), "history": history}


# ------------------------------------------------------------------------------------ export
def export_onnx(net: TipNet, path: str | os.PathLike, metadata: dict[str, Any] | None = None) -> Path:
    """Write the model as ONNX (opset 17): input ``image`` (B, C, 480, 640), outputs
    ``confidence`` (B, K, 15, 20) and ``position`` (B, K, 15, 20, 2) in 640x480 pixels; the K LSTM
    steps are unrolled. ``metadata`` goes into the file's metadata_props."""
    import warnings

    import onnx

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
    model = onnx.load(str(tmp))
    meta = {"format": MODEL_FORMAT, **{k: str(v) for k, v in (metadata or {}).items()}}
    meta.update({f"model.{k}": str(v) for k, v in net.config.items()})
    for key, value in sorted(meta.items()):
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


def score_images(net: TipNet, data: TipImages, threshold: float = 0.5, nms_radius_px: float = 16.0, batch_size: int = 16) -> dict[str, Any]:
    """Detection scores (`suturekit.framework.detection.detection_scores`) of the torch model on
    unaugmented images, in their original pixels, per group and overall."""
    from suturekit.framework.detection import detection_scores

    from .lstm import decode_cells, from_input_pixels, suppress_nearby

    net.eval()
    predictions, truths = [], []
    for start in range(0, len(data), batch_size):
        indices = range(start, min(len(data), start + batch_size))
        images, _ = make_batch(data, indices, 0, 0, augmented=False)
        confidence, position = predict_batch(net, images)
        for j, i in enumerate(indices):
            cand = suppress_nearby(decode_cells(confidence[j], position[j], threshold), nms_radius_px)
            cand[:, :2] = from_input_pixels(cand[:, :2], data.sizes[i])
            predictions.append(cand)
            truths.append(from_input_pixels(data.tips[i], data.sizes[i]))
    out: dict[str, Any] = {}
    for group in sorted(set(data.groups)) + ["overall"]:
        idx = [i for i, g in enumerate(data.groups) if g == group or group == "overall"]
        scores = detection_scores([predictions[i] for i in idx], [truths[i] for i in idx], image_sizes=[data.sizes[i] for i in idx])
        scores.pop("tip_errors_px")
        out[group] = scores
    return out


def train_from_folder(
    data_dir: str | os.PathLike,
    out: str | os.PathLike,
    config: TrainConfig,
    *,
    resume: str | os.PathLike | None = None,
    checkpoint: str | os.PathLike | None = None,
    val_dir: str | os.PathLike | None = None,
    threads: int = 1,
    progress: bool = True,
    log: Callable[[str], None] = print,
) -> dict[str, Any]:
    """`suturekit train`'s work: read the labelled images, train, checkpoint, export."""
    torch.set_num_threads(int(threads))
    out = Path(out)
    checkpoint = Path(checkpoint) if checkpoint is not None else out.with_suffix(".ckpt")
    if resume is not None:
        config.channels = TrainConfig.from_dict(load_checkpoint(Path(resume))["config"]).channels
    labelled = find_labelled_images(data_dir)
    t0 = time.perf_counter()
    data = load_tip_images(labelled, config.channels, progress=progress)
    log(f"{len(data)} images from {data_dir} ({sum(len(t) for t in data.tips)} tips) loaded in {time.perf_counter() - t0:.0f} s")
    val = load_tip_images(find_labelled_images(val_dir), config.channels) if val_dir is not None else None

    def on_epoch(epoch: int, net: TipNet, record: dict[str, float]) -> None:
        line = f"epoch {epoch}: loss {record['loss']:.4f} (position {record['position']:.4f}, confidence {record['confidence']:.4f}) in {record['seconds']:.0f} s"
        if val is not None:
            scores = score_images(net, val)["overall"]
            record.update(val_f1=scores["f1"], val_tip_error_px=scores["median_tip_error_px"])
            line += f"; val F1 {100 * scores['f1']:.2f} %, median tip error {scores['median_tip_error_px']:.2f} px"
        log(line)

    t0 = time.perf_counter()
    net, result = train(data, config, checkpoint=checkpoint, resume=Path(resume) if resume else None, progress=progress, on_epoch=on_epoch)
    seconds = time.perf_counter() - t0
    export_onnx(net, out, {"seed": config.seed, "epochs": config.epochs, "images": len(data), "train_seconds": f"{seconds:.0f}"})
    result.update(out=str(out), checkpoint=str(checkpoint), seconds=seconds, images=len(data))
    log(f"model {out} ({out.stat().st_size / 1e6:.2f} MB) after {seconds / 60:.1f} min; checkpoint {checkpoint}")
    return result
