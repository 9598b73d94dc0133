"""Training the tip refiner (`suturekit.plugins.detectors.refiner`): patches, augmentation, loss,
the loop and the ONNX export. Needs the ``[train]`` extra (torch, onnx).

The refiner learns from the image around points of these kinds, each image's:
the tips, its hard negatives (a scene's other end of the thread, where it enters the tissue),
the candidates a trained LSTM model proposes there (mostly near the tip or the other end, many
on clutter), a few random points and, when asked, the ends of the image's longest lines that the
detector's line-end fallback proposes (``line_ends``) and the points along the ends of its longest
line that its ``thread_points`` propose (``thread_points``). Around each a ``CONTEXT_PX`` square context is kept once
(for a two-scale refiner also one in the image shrunk by ``context_scale``); every epoch cuts a
``PATCH_PX`` patch from it (from both, with the same turn, mirror and scale about the same
point) shifted, rotated by quarter turns, mirrored, scaled and re-toned at random. A patch's target is the tip's offset from its centre: the tip
"is there" (label 1) when the offset is within ``positive_px``, "is not" (label 0) beyond
``negative_px``; the offset is regressed (L1) when the tip lies within ``reach_px``.

Deterministic by seed, like `suturekit.plugins.detectors.training`: the weights from
``torch.manual_seed(seed)``, epoch e's draws from ``numpy.random.default_rng([seed, e])``.
"""
from __future__ import annotations

import math
import os
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import torch
from suturekit.framework.imageops import to_gray

from .labels import LabelledImage
from .lstm import image_to_float
from .model import TipPatchNet
from .refiner import CONTEXT_SCALE, PATCH_PX, REACH_PX, REFINER_FORMAT, extract_patches, prepare_patches, shrink, to_shrunk_pixels
from .ridge_ends import LONGEST_LINES, line_skeleton, ridge_end_points, thread_path_points
from .training import OPSET, Photometry, finish_onnx, loaded_views

CONTEXT_PX = 112  # a patch plus the largest shift and rotation margin
KINDS = ("tip", "negative", "proposal", "random", "line_end", "thread_point")
NO_TIP = 1e4  # offset stored when an image has no tip


STAT_PIXELS = 2048  # pixels kept of each image for its statistics under augmentation
# The LSTM candidates a training image contributes: nearly all its cells' boxes (their
# confidence floor far below the detector's ``proposal_threshold``), so that the refiner also
# learns the distractor ends the LSTM ranks low (noise scenario) and that the detector may pass
# it many proposals.
TRAIN_PROPOSAL_THRESHOLD = 0.0005
TRAIN_PROPOSALS = 16


@dataclass
class RefinerSamples:
    """Contexts (N, CONTEXT_PX, CONTEXT_PX[, C]) uint8 around points of images, the offset of the
    nearest tip from each context's centre (N, 2) in pixels (``NO_TIP`` when none), each point's
    kind (index into ``KINDS``), its image's group (scenario), and for the whole-image
    standardisation the image's index (N,) into ``stat_pixels`` (M, STAT_PIXELS[, C]) uint8,
    random pixels of each image; for a two-scale refiner, ``shrunk_contexts`` around the same
    points in the image `shrink`ed by ``context_scale`` (N, CONTEXT_PX, CONTEXT_PX[, C]) uint8,
    else None."""

    contexts: np.ndarray
    tip_offsets: np.ndarray
    kinds: np.ndarray
    groups: list[str]
    image_index: np.ndarray
    stat_pixels: np.ndarray
    shrunk_contexts: np.ndarray | None = None
    context_scale: float = CONTEXT_SCALE

    def __len__(self) -> int:
        return len(self.contexts)


def nearest_offsets(points: np.ndarray, tips: np.ndarray) -> np.ndarray:
    """(N, 2) the nearest tip minus each point; ``NO_TIP`` rows where there is no tip."""
    points = np.asarray(points, np.float64).reshape(-1, 2)
    tips = np.asarray(tips, np.float64).reshape(-1, 2)
    if len(tips) == 0:
        return np.full((len(points), 2), NO_TIP)
    d = tips[None, :, :] - points[:, None, :]
    return d[np.arange(len(points)), np.argmin(np.hypot(d[..., 0], d[..., 1]), axis=1)]


def collect_samples(labelled: Sequence[LabelledImage], propose: Callable[[np.ndarray], np.ndarray] | None,
                    channels: int = 3, randoms: int = 2, seed: int = 0, progress: bool = False, scales: int = 1,
                    context_scale: float = CONTEXT_SCALE, line_ends: bool = False,
                    max_line_ends: int | None = None, thread_points: bool = False) -> RefinerSamples:
    """Contexts around every image's tips, hard negatives, proposals (``propose(image)`` → (N, 3)
    candidates in the image's pixels, or None), ``randoms`` random points and with ``line_ends``
    the ends of the image's longest lines (`ridge_end_points`, as the detector's line-end fallback
    proposes them; a kind of their own, ``KINDS``; at most ``max_line_ends`` per image, drawn at
    random, seeded), with ``thread_points`` the points along both ends of its longest line
    (`thread_path_points`, as the detector's ``thread_points`` propose them; a kind of their own)
    (``scales`` = 2: also in the image `shrink`ed by ``context_scale``).
    Scene views with a calibration are used rectified and cut as the detector sees them."""
    contexts, offsets, kinds, groups, image_index, stat_pixels, shrunk_contexts = [], [], [], [], [], [], []
    for index, (raw, tips, negatives) in enumerate(loaded_views(labelled, progress, "patches")):
        rng = np.random.default_rng([seed, index])
        h, w = raw.shape[:2]
        proposals = propose(raw)[:, :2] if propose is not None else np.zeros((0, 2))
        image = image_to_float(raw, channels)
        # the line map once for both kinds of line points
        lines = line_skeleton(to_gray(image), longest=LONGEST_LINES) if line_ends or thread_points else None
        ends = ridge_end_points(None, lines=lines) if line_ends else np.zeros((0, 2))
        if max_line_ends is not None and len(ends) > max_line_ends:
            # a draw of its own, so the random points stay those drawn without line ends
            picked = np.random.default_rng([seed, index, 4]).choice(len(ends), size=max_line_ends, replace=False)
            ends = ends[np.sort(picked)]
        path_points = thread_path_points(None, lines=lines) if thread_points else np.zeros((0, 2))
        groups_of_points = [(0, tips), (1, negatives), (2, proposals), (3, rng.uniform((0, 0), (w - 1, h - 1), size=(randoms, 2))),
                            (4, ends), (5, path_points)]
        shrunk = shrink(image, context_scale) if scales == 2 else None
        stat_pixels.append(stat_sample(image, rng))
        for kind, points in groups_of_points:
            points = np.asarray(points, np.float64).reshape(-1, 2)
            if len(points) == 0:
                continue
            patches = extract_patches(image, points, CONTEXT_PX)
            contexts.append(np.clip(patches * 255.0 + 0.5, 0, 255).astype(np.uint8))
            if shrunk is not None:
                coarse = extract_patches(shrunk, to_shrunk_pixels(points, image.shape, shrunk.shape), CONTEXT_PX)
                shrunk_contexts.append(np.clip(coarse * 255.0 + 0.5, 0, 255).astype(np.uint8))
            offsets.append(nearest_offsets(points, tips))
            kinds.append(np.full(len(points), kind, np.int8))
            groups += [labelled[index].group] * len(points)
            image_index.append(np.full(len(points), index, np.int32))
    return RefinerSamples(np.concatenate(contexts), np.concatenate(offsets), np.concatenate(kinds), groups,
                          np.concatenate(image_index), np.stack(stat_pixels),
                          np.concatenate(shrunk_contexts) if shrunk_contexts else None, context_scale)


def stat_sample(image: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """``STAT_PIXELS`` random pixels of a float image in [0, 1], as uint8."""
    flat = image.reshape(-1, *image.shape[2:])
    picked = flat[rng.integers(len(flat), size=STAT_PIXELS)]
    return np.clip(picked * 255.0 + 0.5, 0, 255).astype(np.uint8)


@dataclass
class RefinerConfig:
    """Everything a refiner training run depends on (stored in the model's metadata)."""

    epochs: int = 12
    seed: int = 0
    batch_size: int = 128
    lr: float = 2e-3
    min_lr_fraction: float = 0.02
    samples_per_epoch: int = 12000
    tip_share: float = 0.4  # share of patches cut around a tip (at a random shift up to tip_shift_px)
    tip_shift_px: float = 22.0
    other_shift_px: float = 8.0
    positive_px: float = 6.0
    negative_px: float = 14.0
    position_weight: float = 0.25  # of the L1 term (pixels / 4) against the cross-entropy
    other_weights: tuple[float, float, float] = (2.0, 2.0, 1.0)  # how often the other patches are of negatives, proposals, random points
    line_end_weight: float = 1.0  # and, with line_ends, of line ends (a kind of their own: they outnumber the proposals)
    channels: int = 3
    scales: int = 2  # 2: a two-scale refiner (also the image shrunk by context_scale, `refiner.shrink`); 1: one scale
    context_scale: float = CONTEXT_SCALE
    line_ends: bool = False  # the ends of each view's longest lines (`ridge_end_points`) learnt from too, a kind of their own
    max_line_ends: int | None = 12  # with line_ends: at most this many per image, drawn at random (~49 per view; each a stored context)
    thread_points: bool = False  # the points along both ends of each view's longest line (`thread_path_points`) learnt from too, a kind of their own
    thread_point_weight: float = 1.0  # with thread_points: their share of the other patches

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def other_patch_p(kinds: np.ndarray, config: RefinerConfig) -> np.ndarray | None:
    """The probability of drawing each of the non-tip samples of ``kinds``: each kind's share
    of the other patches as its weight asks (``other_weights``, ``line_end_weight``,
    ``thread_point_weight``) whatever its
    count, among the kinds present; None when no kind present has a weight."""
    kinds = np.asarray(kinds)
    kind_weight = np.array([0.0, *config.other_weights, config.line_end_weight, config.thread_point_weight])[kinds]
    counts = np.bincount(kinds, minlength=len(KINDS))[kinds]
    p = kind_weight / np.maximum(counts, 1)
    return p / p.sum() if p.sum() > 0 else None


def make_patch_batch(samples: RefinerSamples, indices: Sequence[int], rng: np.random.Generator,
                     config: RefinerConfig) -> tuple[torch.Tensor, torch.Tensor]:
    """Augmented patches (B, C, PATCH_PX, PATCH_PX) and the tip's offset from each patch centre
    (B, 2) in the patch's pixels (``NO_TIP`` size when no tip)."""
    patches, targets = [], []
    centre_ctx = (CONTEXT_PX - 1) / 2.0
    centre_patch = (PATCH_PX - 1) / 2.0
    for i in indices:
        # half of a tip's patches are centred within positive_px (the "tip here" the second look
        # sees), the rest anywhere within tip_shift_px (to learn the offset, and near misses)
        reach = config.other_shift_px if samples.kinds[i] != 0 else config.positive_px if rng.random() < 0.5 else config.tip_shift_px
        radius, angle = reach * math.sqrt(rng.random()), rng.uniform(0, 2 * math.pi)
        shift = np.array([radius * math.cos(angle), radius * math.sin(angle)])
        k = int(rng.integers(4))
        rotation = np.array([[1, 0], [0, 1]], np.float64)
        for _ in range(k):
            rotation = np.array([[0, -1], [1, 0]], np.float64) @ rotation
        if rng.random() < 0.5:
            rotation = np.array([[-1, 0], [0, 1]], np.float64) @ rotation
        m = rotation * float(np.exp(rng.uniform(np.log(0.85), np.log(1.18))))
        # patch = m (context - centre_ctx - shift) + centre_patch
        affine = np.hstack([m, (centre_patch - m @ (np.array([centre_ctx, centre_ctx]) + shift))[:, None]])
        context = samples.contexts[i]
        patch = cv2.warpAffine(context, affine, (PATCH_PX, PATCH_PX), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        coarse = None
        if samples.shrunk_contexts is not None:
            # the same turn and scale about the same point, the shift in the shrunk image's pixels
            coarse_affine = np.hstack([m, (centre_patch - m @ (np.array([centre_ctx, centre_ctx]) + shift / samples.context_scale))[:, None]])
            coarse = cv2.warpAffine(samples.shrunk_contexts[i], coarse_affine, (PATCH_PX, PATCH_PX), flags=cv2.INTER_LINEAR,
                                    borderMode=cv2.BORDER_REPLICATE)
        look = Photometry.draw(rng, patch.shape[2] if patch.ndim == 3 else 1)
        # the whole image's statistics after the same photometry (as `training.augment` does)
        pixels = samples.stat_pixels[samples.image_index[i]].reshape(1, STAT_PIXELS, -1)  # an image's shape: gains apply
        stat = np.power(pixels.astype(np.float32) / 255.0, np.float32(look.gamma))
        mean = float(stat.mean())
        stat = np.clip(look.tone(stat, mean), 0, 1)
        x = look.apply(np.power(patch.astype(np.float32) / 255.0, np.float32(look.gamma)), mean, rng)
        if coarse is not None:
            x_coarse = look.apply(np.power(coarse.astype(np.float32) / 255.0, np.float32(look.gamma)), mean, rng)
            x = np.concatenate([x.reshape(PATCH_PX, PATCH_PX, -1), x_coarse.reshape(PATCH_PX, PATCH_PX, -1)], axis=-1)
        patches.append(prepare_patches(x[None], float(stat.mean()), float(np.sqrt(stat.var() + look.noise_sigma ** 2)))[0])
        offset = samples.tip_offsets[i]
        targets.append(m @ (offset - shift) if abs(offset[0]) < NO_TIP / 2 else np.full(2, NO_TIP))
    return torch.from_numpy(np.stack(patches)), torch.as_tensor(np.array(targets), dtype=torch.float32)


def refiner_loss(logits: torch.Tensor, offsets: torch.Tensor, targets: torch.Tensor,
                 config: RefinerConfig) -> tuple[torch.Tensor, dict[str, float]]:
    """Cross-entropy on "the tip is at the centre" (ignoring the band between ``positive_px``
    and ``negative_px``) plus the L1 distance of the predicted offset, where the tip is within
    reach; averaged over the batch."""
    distance = torch.linalg.vector_norm(targets, dim=1)
    label = (distance <= config.positive_px).float()
    weight = ((distance <= config.positive_px) | (distance >= config.negative_px)).float()
    confidence = (torch.nn.functional.binary_cross_entropy_with_logits(logits, label, reduction="none") * weight).mean()
    near = targets.abs().max(dim=1).values <= REACH_PX
    position = ((offsets - targets).abs().sum(dim=1)[near] / 4.0).sum() / max(1, len(targets))
    total = confidence + config.position_weight * position
    return total, {"confidence": confidence.item(), "position": position.item()}


def train_refiner(samples: RefinerSamples, config: RefinerConfig, progress: bool = False,
                  on_epoch: Callable[[int, TipPatchNet, dict[str, float]], None] | None = None) -> TipPatchNet:
    """Train a `TipPatchNet` on ``samples`` (Adam, cosine-decayed learning rate); eval mode."""
    if config.scales not in (1, 2) or (samples.shrunk_contexts is not None) != (config.scales == 2):
        raise ValueError(f"a {config.scales}-scale refiner needs samples {'with' if config.scales == 2 else 'without'} shrunk contexts "
                         "(collect_samples(..., scales=config.scales))")
    torch.manual_seed(config.seed)
    net = TipPatchNet(config.channels * config.scales, REACH_PX)
    optimizer = torch.optim.Adam(net.parameters(), lr=config.lr)
    tips = np.flatnonzero(samples.kinds == 0)
    others = np.flatnonzero(samples.kinds != 0)
    other_p = other_patch_p(samples.kinds[others], config)
    per_epoch = max(1, config.samples_per_epoch // config.batch_size)
    total = per_epoch * config.epochs
    for epoch in range(config.epochs):
        net.train()
        rng = np.random.default_rng([config.seed, epoch])
        sums = {"loss": 0.0, "confidence": 0.0, "position": 0.0}
        t0 = time.perf_counter()
        bar: Any = range(per_epoch)
        if progress:
            from tqdm import tqdm

            bar = tqdm(bar, desc=f"refiner epoch {epoch + 1}/{config.epochs}", unit="batch", leave=False)
        for b in bar:
            step = epoch * per_epoch + b
            t = step / max(1, total)
            for group in optimizer.param_groups:
                group["lr"] = config.lr * (config.min_lr_fraction + (1 - config.min_lr_fraction) * 0.5 * (1 + math.cos(math.pi * t)))
            from_tips = rng.random(config.batch_size) < config.tip_share
            indices = np.where(from_tips, rng.choice(tips, config.batch_size), rng.choice(others, config.batch_size, p=other_p)) if len(tips) and len(others) else rng.integers(len(samples), size=config.batch_size)
            patches, targets = make_patch_batch(samples, indices, rng, config)
            logits, offsets = net(patches)
            loss, parts = refiner_loss(logits, offsets, targets, config)
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()
            sums["loss"] += loss.item()
            sums["confidence"] += parts["confidence"]
            sums["position"] += parts["position"]
        record = {key: value / per_epoch for key, value in sums.items()}
        record.update(epoch=epoch + 1, seconds=time.perf_counter() - t0)
        if on_epoch is not None:
            on_epoch(epoch + 1, net, record)
    net.eval()
    return net


def export_refiner(net: TipPatchNet, path: str | os.PathLike, metadata: dict[str, Any] | None = None, scales: int = 1,
                   context_scale: float = CONTEXT_SCALE) -> Path:
    """Write the refiner as ONNX (opset 17): input ``patch`` (N, C·scales, PATCH_PX, PATCH_PX),
    outputs ``logit`` (N,) and ``offset`` (N, 2) in pixels; ``metadata`` into its
    metadata_props (``input.scales`` = 2 and ``input.context_scale`` for a two-scale refiner)."""
    import warnings


    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    net = net.eval()
    dummy = torch.zeros(1, net.config["in_channels"], PATCH_PX, PATCH_PX)
    tmp = path.with_name(path.name + ".tmp")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        torch.onnx.export(net, (dummy,), str(tmp), opset_version=OPSET, input_names=["patch"], output_names=["logit", "offset"],
                          dynamic_axes={"patch": {0: "n"}, "logit": {0: "n"}, "offset": {0: "n"}}, dynamo=False)
    two_scale = {"input.scales": "2", "input.context_scale": f"{context_scale:g}"} if scales == 2 else {}
    meta = {"format": REFINER_FORMAT, "input.standardise": "image", **two_scale,
            **{k: str(v) for k, v in (metadata or {}).items()}}
    return finish_onnx(tmp, path, meta)


def set_threshold(path: str | os.PathLike, threshold: float) -> None:
    """Write ``threshold`` into a model file's metadata (the confidence the plugin uses by default)."""
    import onnx

    model = onnx.load(str(path))
    kept = [(p.key, p.value) for p in model.metadata_props if p.key != "threshold"]
    del model.metadata_props[:]
    for key, value in kept + [("threshold", f"{float(threshold):.4g}")]:
        entry = model.metadata_props.add()
        entry.key, entry.value = key, value
    onnx.save(model, str(path))


def choose_refiner_threshold(rows: Sequence[dict[str, Any]], candidates: Sequence[float] = tuple(np.round(np.arange(0.05, 0.96, 0.05), 2)),
                             ) -> tuple[float, float]:
    """The confidence threshold with the best F1 over `evaluate_detector` rows (run with a
    threshold below all of ``candidates``); ties go to the one nearest 0.5. Returns (threshold, F1)."""
    from suturekit.framework.detection import detection_scores

    best: tuple[tuple[float, float], float, float] | None = None
    for threshold in candidates:
        scores = detection_scores([np.asarray(r["candidates"]).reshape(-1, 3) for r in rows],
                                  [np.asarray(r["truth"]).reshape(-1, 2) for r in rows],
                                  image_sizes=[tuple(r["image_size"]) for r in rows], threshold=float(threshold))
        key = (round(scores["f1"], 6), -abs(float(threshold) - 0.5))
        if best is None or key > best[0]:
            best = (key, float(threshold), scores["f1"])
    assert best is not None
    return best[1], best[2]


def train_refiner_from_folder(
    data_dir: str | os.PathLike, out: str | os.PathLike, lstm_model: str | os.PathLike | None, config: RefinerConfig, *,
    val_dir: str | os.PathLike | None = None, threads: int = 1, rectified_only: bool = True, progress: bool = True,
    log: Callable[[str], None] = print,
) -> dict[str, Any]:
    """`suturekit train --refiner`'s work: collect patches around the tips, hard negatives and
    the proposals of ``lstm_model`` (None: the bundled one) on ``data_dir``, train, export; with
    ``val_dir`` (scene folders), choose the refiner's threshold there by F1 of the whole detector."""
    from .labels import find_labelled_images
    from .lstm import LSTMDetector

    torch.set_num_threads(int(threads))
    out = Path(out)
    labelled = find_labelled_images(data_dir, rectified=True)
    if rectified_only and any(item.rectify is not None for item in labelled):
        labelled = [item for item in labelled if item.rectify is not None]
    proposer = LSTMDetector(LSTMDetector.Params(model=None if lstm_model is None else str(lstm_model), refine=False,
                                                threshold=TRAIN_PROPOSAL_THRESHOLD, max_candidates=TRAIN_PROPOSALS))
    t0 = time.perf_counter()
    samples = collect_samples(labelled, proposer.detect, config.channels, seed=config.seed, progress=progress, scales=config.scales,
                              context_scale=config.context_scale, line_ends=config.line_ends,
                              max_line_ends=config.max_line_ends, thread_points=config.thread_points)
    counts = {kind: int(np.sum(samples.kinds == k)) for k, kind in enumerate(KINDS)}
    log(f"{len(samples)} patches from {len(labelled)} images of {data_dir} {counts} in {time.perf_counter() - t0:.0f} s")

    def on_epoch(epoch: int, net: TipPatchNet, record: dict[str, float]) -> None:
        log(f"refiner epoch {epoch}: loss {record['loss']:.4f} (confidence {record['confidence']:.4f}, position {record['position']:.4f}) "
            f"in {record['seconds']:.0f} s")

    t0 = time.perf_counter()
    net = train_refiner(samples, config, progress=progress, on_epoch=on_epoch)
    seconds = time.perf_counter() - t0
    metadata: dict[str, Any] = {"seed": config.seed, "epochs": config.epochs, "images": len(labelled), "train_seconds": f"{seconds:.0f}",
                                "proposals_from": str(proposer.model_path.name) + (" + line ends" if config.line_ends else "")
                                + (" + thread points" if config.thread_points else ""),
                                "thread_points": "true" if config.thread_points else "false"}
    export_refiner(net, out, metadata, scales=config.scales, context_scale=config.context_scale)
    result: dict[str, Any] = {"out": str(out), "seconds": seconds, "patches": len(samples), "config": config.to_dict()}
    if val_dir is not None:
        from suturekit.framework.detection import evaluate_detector

        detector = LSTMDetector(LSTMDetector.Params(model=None if lstm_model is None else str(lstm_model), refiner_model=str(out),
                                                    threshold=0.01, max_candidates=8, threads=threads))
        rows = evaluate_detector(val_dir, detector)["rows"]
        threshold, f1 = choose_refiner_threshold(rows)
        set_threshold(out, threshold)
        result.update(threshold=threshold, val_f1=f1)
        log(f"refiner threshold {threshold:.2f} (best F1 on --val: {100 * f1:.2f} %)")
    log(f"refiner {out} ({out.stat().st_size / 1e6:.2f} MB) after {seconds / 60:.1f} min")
    return result
