"""The paper's learned tip detector (Section II; after Stewart et al., CVPR 2016), run with
onnxruntime.

On a rectified view (a pipeline's detector input) only the box around the pixels that show the
original image is looked at (`content_window`): on a converging rig the rest of the frame is
replicated border, and resizing the whole frame would halve the thread's resolution again.
The image is resized to 640x480 (the paper's input), kept in BGR colour (grey images are
repeated into three channels; a model trained with ``--grey`` takes grey), standardised (zero
mean, unit deviation over the image, then squashed into (-4, 4)), and a small CNN encodes it
into a 20x15 grid of cells (stride 32). In each cell an LSTM decodes up to K = 3 tip boxes in
falling confidence, each step conditioned on the previous one (its hidden state and the
previous box fed back); a box is the 32 px label box of the tip at 640x480, so a step gives a
confidence and the tip's position, which a rezoom step refines from the fine feature maps
around it (TensorBox's refinement). Decoding in a cell stops at the first step below the
confidence threshold. Candidates of all cells are merged by non-maximum suppression (within
``nms_radius_px`` at 640x480), best first, and mapped back to the pixels of the image given;
with ``thread_points`` (on by default) points along both ends of the view's longest line join
them (`suturekit.plugins.detectors.ridge_ends.thread_path_points`: where a clutter stroke touches
the thread's free end, the LSTM at 640x480 often proposes nothing there).
The final choice among them (``refine``, on by default): each candidate is looked at again in a
full-resolution patch by a small CNN (`suturekit.plugins.detectors.refiner`) that tells the
free end from the thread's other end and from clutter and puts the tip to a pixel; its
probability, its log-odds raised by ``proposal_weight`` times the log of the LSTM's confidence
(the LSTM saw the whole image), is the candidate's confidence and the threshold applies to it
(the LSTM's own decoding then stops at ``proposal_threshold``). Once both views ran, `reconcile`
weighs each refined candidate by the other view's support for it on its rectified row
(``stereo_weight``, `stereo_support`) and, where one view is sure and the other is not, searches
that row in the other view (``stereo_search``).
The model is trained with the Hungarian loss of eq. 1 (see
`suturekit.plugins.detectors.training`, which needs the ``[train]`` extra); this module needs only
numpy, OpenCV and onnxruntime, never torch. The bundled model and how it was made:
``MODEL_CARD.md`` beside this file.

The ONNX model takes ``image`` (B, C, 480, 640) float32 (`prepare_image`) and gives
``confidence`` (B, K, 15, 20) in [0, 1] and ``position`` (B, K, 15, 20, 2), the tip (x, y) in
640x480 pixels, for each decoding step of each cell. Its metadata holds the format name and
the confidence threshold chosen on validation data when it was trained.
"""
from __future__ import annotations

import os
from pathlib import Path
from typing import Any, NamedTuple

import cv2
import numpy as np
from pydantic import Field
from suturekit.framework.errors import ReconstructionError, UsageError
from suturekit.framework.hookspecs import hookimpl
from suturekit.framework.imageops import to_gray, unit_float
from suturekit.framework.plugin import Detector, DetectorParams, StageContext

from ._onnx import open_session

INPUT_SIZE = (640, 480)  # (width, height) the model sees, the paper's
CELL_PX = 32  # grid stride at INPUT_SIZE
GRID_SHAPE = (INPUT_SIZE[1] // CELL_PX, INPUT_SIZE[0] // CELL_PX)  # (rows, cols) = (15, 20)
MIN_STD = 0.02  # standardisation floor: a flat image is not blown up into noise
SQUASH = 4.0  # standardised values are squashed into (-4, 4): a dark thread on a plain light board
# lies some 15 deviations below the mean, on tissue 3; the network should not see the difference
BUNDLED_MODEL = Path(__file__).with_name("lstm.onnx")
MODEL_FORMAT = "suturekit.lstm-tip/1"
DEFAULT_THRESHOLD = 0.5


# ------------------------------------------------------------------------------ pure functions
def image_to_float(image: np.ndarray, channels: int) -> np.ndarray:
    """``image`` (HxW grey, HxWx3 BGR, HxWx4 BGRA; uint8, uint16 or float in [0, 1]) as float32
    HxW (``channels`` = 1, grey) or HxWx3 BGR (``channels`` = 3) in [0, 1]."""
    image = np.asarray(image)
    if channels == 1:
        return to_gray(image)
    if channels != 3:
        raise ValueError(f"channels must be 1 or 3, got {channels}")
    if image.ndim == 3 and image.shape[2] == 4:
        image = image[:, :, :3]
    if image.ndim == 2 or (image.ndim == 3 and image.shape[2] == 1):
        gray = to_gray(image)
        return np.repeat(gray[:, :, None], 3, axis=2)
    scale = {np.dtype(np.uint8): 1 / 255.0, np.dtype(np.uint16): 1 / 65535.0}.get(image.dtype)
    out = image.astype(np.float32) * np.float32(scale) if scale else unit_float(image)
    return out


def resize_to_input(image: np.ndarray) -> np.ndarray:
    """An image resized to the model's 640x480 (area interpolation when shrinking)."""
    height, width = image.shape[:2]
    if (width, height) == INPUT_SIZE:
        return image
    shrink = width >= INPUT_SIZE[0] and height >= INPUT_SIZE[1]
    return cv2.resize(image, INPUT_SIZE, interpolation=cv2.INTER_AREA if shrink else cv2.INTER_LINEAR)


def standardize(image: np.ndarray, mean: float | None = None, std: float | None = None, squashed: bool = True) -> np.ndarray:
    """float32 HxW or HxWxC in [0, 1] → (C, H, W) with zero mean and unit deviation over the
    whole image (the deviation floored at ``MIN_STD``; ``mean`` and ``std`` if given), so exposure
    and gain do not matter, then (``squashed``) squashed smoothly into (-SQUASH, SQUASH) (`squash`).
    Models from before the squash (no ``input.squash`` in their metadata) take it unsquashed."""
    image = np.asarray(image, np.float32)
    if image.ndim == 2:
        image = image[:, :, None]
    mean = float(image.mean()) if mean is None else mean
    std = max(float(image.std()) if std is None else std, MIN_STD)
    z = (image - np.float32(mean)) / np.float32(std)
    return np.ascontiguousarray((squash(z) if squashed else z).transpose(2, 0, 1), dtype=np.float32)


def squash(x: np.ndarray) -> np.ndarray:
    """``SQUASH * tanh(x / SQUASH)``: the identity near 0, bounded far out."""
    return np.float32(SQUASH) * np.tanh(x * np.float32(1.0 / SQUASH))


def prepare_image(image: np.ndarray, channels: int = 1, squashed: bool = True) -> np.ndarray:
    """The model's input (1, C, 480, 640) float32 for an image of any size and type."""
    return standardize(resize_to_input(image_to_float(image, channels)), squashed=squashed)[None]


def to_input_pixels(points: np.ndarray, image_size: tuple[int, int]) -> np.ndarray:
    """(N, 2) points from an image of ``image_size`` (width, height) to 640x480 pixels (pixel
    centres at integers, as cv2.resize maps them)."""
    points = np.asarray(points, np.float64).reshape(-1, 2)
    scale = np.array([INPUT_SIZE[0] / image_size[0], INPUT_SIZE[1] / image_size[1]])
    return (points + 0.5) * scale - 0.5


def from_input_pixels(points: np.ndarray, image_size: tuple[int, int]) -> np.ndarray:
    """The inverse of `to_input_pixels`."""
    points = np.asarray(points, np.float64).reshape(-1, 2)
    scale = np.array([image_size[0] / INPUT_SIZE[0], image_size[1] / INPUT_SIZE[1]])
    return (points + 0.5) * scale - 0.5


def content_window(valid: np.ndarray, pad: int = 8) -> tuple[int, int, int, int]:
    """The box (x0, y0, x1, y1), ``x1``/``y1`` exclusive, around the True pixels of ``valid``
    (HxW bool), grown by ``pad`` px and clipped to the image; the whole image when none is True.

    A rectified view of a converging rig shows the original image in about half of its frame,
    the rest being the replicated border (`suturekit.framework.stereo`); the detector looks at
    this box only, so the thread keeps about the resolution it has in the original image and
    the border's streaks are not taken for threads.
    """
    valid = np.asarray(valid, bool)
    h, w = valid.shape[:2]
    rows, cols = np.flatnonzero(valid.any(axis=1)), np.flatnonzero(valid.any(axis=0))
    if len(rows) == 0:
        return 0, 0, w, h
    return (max(0, int(cols[0]) - pad), max(0, int(rows[0]) - pad), min(w, int(cols[-1]) + 1 + pad), min(h, int(rows[-1]) + 1 + pad))


def decode_cells(confidence: np.ndarray, position: np.ndarray, threshold: float) -> np.ndarray:
    """Every cell's decoded boxes as candidates (N, 3) = (x, y, confidence), best first.

    ``confidence`` is (K, rows, cols), ``position`` (K, rows, cols, 2), step k of each cell's
    LSTM at [k]. A cell's sequence ends at its first step below ``threshold`` (Section II-A:
    "the detection is terminated when the LSTM is unable to find a new box with a confidence
    above the threshold"), so later steps never count even if they score higher.
    """
    confidence = np.asarray(confidence, np.float64)
    position = np.asarray(position, np.float64)
    alive = np.cumprod(confidence >= threshold, axis=0).astype(bool)
    cand = np.concatenate([position[alive], confidence[alive][:, None]], axis=1)
    return cand[np.argsort(-cand[:, 2], kind="stable")]


def suppress_nearby(candidates: np.ndarray, radius: float, limit: int | None = None) -> np.ndarray:
    """Greedy non-maximum suppression of point candidates (N, 3) sorted best first: a candidate
    within ``radius`` of a better kept one is dropped. At most ``limit`` are kept."""
    candidates = np.asarray(candidates, np.float64).reshape(-1, 3)
    kept: list[int] = []
    for i in range(len(candidates)):
        if limit is not None and len(kept) >= limit:
            break
        if kept:
            d = np.hypot(*(candidates[kept, :2] - candidates[i, :2]).T)
            if np.any(d <= radius):
                continue
        kept.append(i)
    return candidates[kept]


def merge_candidates(candidates: np.ndarray, more: np.ndarray, radius: float) -> np.ndarray:
    """Two sets of (x, y, confidence) candidates as one, best first (a stable sort: ties keep
    ``candidates`` first), those within ``radius`` of a better one merged into it (`suppress_nearby`)."""
    both = np.vstack([np.asarray(candidates, np.float64).reshape(-1, 3), np.asarray(more, np.float64).reshape(-1, 3)])
    return suppress_nearby(both[np.argsort(-both[:, 2], kind="stable")], radius)


def one_tip_posterior(probability: np.ndarray) -> np.ndarray:
    """Each candidate's probability of being THE tip when at most one of them is.

    With independent probabilities p_i that each candidate is a tip, and the knowledge that a view
    shows one free end (the contract's one thread), candidate i is the tip with probability
    o_i / (1 + sum_j o_j), o_i = p_i / (1 - p_i): a second, nearly as likely candidate (the other
    end, a distractor) lowers the confidence of both. The order is kept.
    """
    p = np.clip(np.asarray(probability, np.float64), 0.0, 1.0 - 1e-9)
    odds = p / (1.0 - p)
    return odds / (1.0 + odds.sum())


def stereo_support(left: np.ndarray, right: np.ndarray, tolerance: float) -> tuple[np.ndarray, np.ndarray]:
    """For each candidate (x, y, p) of the left and of the right rectified view, the highest ``p``
    among the other view's candidates that could be the same point: on its rectified row (rows
    within ``tolerance``) and at a positive disparity (x_left - x_right > 0); 0 where none is.
    The epipolar constraint of the rectified pair (Section III's matching along rows)."""
    left = np.asarray(left, np.float64).reshape(-1, 3)
    right = np.asarray(right, np.float64).reshape(-1, 3)
    if len(left) == 0 or len(right) == 0:
        return np.zeros(len(left)), np.zeros(len(right))
    same = (np.abs(left[:, None, 1] - right[None, :, 1]) <= tolerance) & (left[:, None, 0] - right[None, :, 0] > 0)
    return np.where(same, right[None, :, 2], 0.0).max(axis=1), np.where(same, left[:, None, 2], 0.0).max(axis=0)


def weigh_by_support(probability: np.ndarray, support: np.ndarray, weight: float) -> np.ndarray:
    """A candidate's probability with its odds multiplied by 1 + ``weight`` · ``support`` (the
    other view's best probability for the same point, `stereo_support`): a tip the refiner saw in
    both views counts more than one it saw in one view only. ``weight`` = 0 changes nothing."""
    p = np.clip(np.asarray(probability, np.float64), 0.0, 1.0 - 1e-9)
    odds = p / (1.0 - p) * (1.0 + float(weight) * np.asarray(support, np.float64))
    return odds / (1.0 + odds)


# --------------------------------------------------------------------------------------- plugin
def average_with_mirror(confidence: np.ndarray, position: np.ndarray, mirrored_confidence: np.ndarray,
                        mirrored_position: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Average the outputs on an image with those on its left-right mirror image.

    640 px is exactly 20 cells, so mirroring maps cell column c onto column 19 - c and a
    position x onto 639 - x; step k of a cell is averaged with step k of its mirror cell (the
    positions weighted by their confidences).
    """
    mirrored_confidence = mirrored_confidence[:, :, ::-1]
    mirrored_position = mirrored_position[:, :, ::-1].copy()
    mirrored_position[..., 0] = INPUT_SIZE[0] - 1 - mirrored_position[..., 0]
    weight = confidence / np.maximum(confidence + mirrored_confidence, 1e-12)
    averaged = weight[..., None] * position + (1 - weight[..., None]) * mirrored_position
    return 0.5 * (confidence + mirrored_confidence), averaged


class LSTMParams(DetectorParams):
    model: str | None = Field(None, description="path to the ONNX model; None: the bundled plugins/detectors/lstm.onnx")
    threshold: float | None = Field(
        None, gt=0, lt=1,
        description="candidates below this confidence are dropped; without refine it also ends a cell's decoding (None: the model's own - the refiner's with refine - chosen on validation data when it was trained, else 0.5)",
    )
    max_candidates: int = Field(5, ge=1, le=100, description="at most this many candidates, best first")
    nms_radius_px: float = Field(16.0, ge=0, description="candidates closer than this (at 640x480) merge into the best one")
    fallback: bool = Field(True, description="when nothing reaches the threshold, give the single most confident box anyway")
    crop_to_valid: bool = Field(
        True, description="on a rectified view, look only at the box around its valid pixels (the original image), not the replicated border",
    )
    refine: bool = Field(
        True, description="look at each candidate again in a full-resolution patch (the refiner) for the final choice and position",
    )
    refiner_model: str | None = Field(None, description="path to the ONNX refiner; None: the bundled plugins/detectors/lstm_refiner.onnx")
    proposal_threshold: float = Field(0.05, gt=0, lt=1, description="with refine: the LSTM confidence that ends a cell's decoding")
    proposals: int = Field(8, ge=1, le=100, description="with refine: at most this many LSTM candidates go to the refiner")
    proposal_weight: float = Field(
        0.2, ge=0, le=4,
        description="with refine: a candidate's log-odds of being the tip gain this times the log of its LSTM confidence (0: the refiner's probability alone)",
    )
    stereo_search: bool = Field(
        True, description="with refine: when one view's tip has no confident candidate on its rectified row in the other view, look along that row there with the refiner",
    )
    search_step_px: float = Field(12.0, gt=0, description="with stereo_search: the spacing of the looks along the row")
    stereo_weight: float = Field(
        8.0, ge=0, le=100,
        description="with refine: a candidate's odds of being the tip are multiplied by 1 + this times the best refiner probability among the other view's candidates on its rectified row (0: each view alone)",
    )
    ridge_fallback: bool = Field(
        True,
        description="with refine: when the reconciled tips are in doubt (either below the threshold, or on different rectified rows), the ends of the image's longest lines (`ridge_end_points`) join each view's refined candidates and the views are reconciled again; that choice stands where both views' tips reach ridge_accept on one row",
    )
    ridge_accept: float = Field(
        0.6, gt=0, lt=1,
        description="with ridge_fallback: its choice stands only where both views' tips reach this confidence on one rectified row (the line ends are many; a clutter end the refiner half believes, at the thread's depth in both views, is not enough)",
    )
    ridge_prior: float = Field(
        0.05, gt=0, le=1, description="with ridge_fallback: the proposal confidence a line end is weighed by (as an LSTM confidence, see proposal_weight)",
    )
    thread_points: bool = Field(
        True,
        description="with refine: points along both ends of the image's longest line (`thread_path_points`: its last few steps, and where its grey steps, the tip of a thread that a clutter stroke touches) join the LSTM's proposals (the LSTM, seeing the image at 640x480, often proposes nothing there)",
    )
    thread_prior: float = Field(
        0.05, gt=0, le=1, description="with thread_points: the proposal confidence those points are weighed by (as an LSTM confidence, see proposal_weight)",
    )
    row_pairing: bool = Field(
        True,
        description="with refine: when the reconciled tips still lie on different rectified rows (the views cannot both be right, and no trace pairs them), the refiner looks along each view's tip row in the other view (a find counts from row_pairing_min, below the threshold too) and the pair with the higher product of the two views' probabilities is kept (`pair_on_rows`)",
    )
    row_pairing_min: float = Field(
        0.25, ge=0, lt=1,
        description="with row_pairing: a point found along the other view's tip row counts only from this refiner probability (0.25, measured on the tuning scenes: the finds below were clutter, and one view's own candidate a few rows off then still traces better)",
    )
    alternatives: int = Field(
        0, ge=0, le=5,
        description="with refine: offer up to this many other tip pairs on one rectified row (from the refined candidates, by the product of the two views' probabilities, each differing from the chosen pair and from each other in a view); the runner traces from them when the chosen pair's run fails or its thread is shorter than alternatives_below_mm, and keeps the longest thread (0: none offered)",
    )
    alternatives_below_mm: float = Field(
        0.0, ge=0, description="with alternatives: they are also tried when the thread from the chosen tips is shorter than this (mm; 0: only when its run fails)",
    )
    alternatives_min: float = Field(
        0.01, ge=0, lt=1, description="with alternatives: a pair is offered only where the product of its two refiner probabilities reaches this",
    )
    one_tip: bool = Field(
        True, description="with refine: a view shows one free end, so a candidate's confidence is the probability that it is the tip and no other is",
    )
    flip_average: bool = Field(False, description="also run on the mirrored image and average (twice the time)")
    threads: int = Field(1, ge=1, le=16, description="onnxruntime intra-op threads")


class SeenView(NamedTuple):
    """What `LSTMDetector.detect` keeps of a view for the stereo steps of `LSTMDetector.reconcile`."""

    picture: np.ndarray  # the float picture the refiner saw (the content window)
    origin: tuple[int, int]  # its top-left corner (x0, y0) in the view
    refined: np.ndarray  # every refined candidate (N, 3) in the view's pixels, before the choice
    lines: tuple[np.ndarray, np.ndarray] | None = None  # the picture's `line_skeleton` (None: not built)


class LSTMDetector(Detector):
    """The learned tip detector of the paper: CNN + LSTM decoding boxes per cell (Section II)."""

    name = "lstm"
    Params = LSTMParams

    def __init__(self, params: LSTMParams | None = None) -> None:
        super().__init__(params)
        path = Path(self.params.model) if self.params.model is not None else BUNDLED_MODEL
        self.model_path = path
        self.session, self.channels, self.metadata = load_session(path, self.params.threads)
        self.input_name = self.session.get_inputs()[0].name
        self.squashed = "input.squash" in self.metadata
        self.refiner = None
        if self.params.refine:
            from .refiner import TipRefiner

            self.refiner = TipRefiner(self.params.refiner_model, self.params.threads)
        self._seen: dict[str, SeenView] = {}
        own = self.refiner.metadata if self.refiner is not None else self.metadata
        self.threshold = self.params.threshold if self.params.threshold is not None else model_threshold(own)

    def predict(self, image: np.ndarray, *, as_float: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """The raw per-cell outputs (confidence (K, 15, 20), position (K, 15, 20, 2) at 640x480);
        with ``flip_average``, averaged with those of the mirrored image (`average_with_mirror`).
        ``as_float``: ``image_to_float(image, self.channels)`` when the caller has it already."""
        if as_float is None:
            as_float = image_to_float(image, self.channels)
        x = standardize(resize_to_input(as_float), squashed=self.squashed)[None]
        if not self.params.flip_average:
            confidence, position = self.session.run(None, {self.input_name: x})
            return confidence[0], position[0]
        confidence, position = self.session.run(None, {self.input_name: np.concatenate([x, x[:, :, :, ::-1]])})
        return average_with_mirror(confidence[0], position[0], confidence[1], position[1])

    def detect(self, image: np.ndarray, ctx: StageContext | None = None) -> np.ndarray:
        p = self.params
        image = np.asarray(image)
        x0, y0 = 0, 0
        if p.crop_to_valid and ctx is not None and ctx.rectification is not None and ctx.view in ("left", "right"):
            valid = ctx.rectification.valid_mask(ctx.view, margin=0)
            if valid.shape == image.shape[:2]:
                x0, y0, x1, y1 = content_window(valid)
                image = image[y0:y1, x0:x1]
        size = (image.shape[1], image.shape[0])
        # the refiner looks at the same float picture as the LSTM when it takes the same channels
        as_float = image_to_float(image, self.channels)
        confidence, position = self.predict(image, as_float=as_float)
        if self.refiner is None:
            cand = decode_cells(confidence, position, self.threshold)
            if len(cand) == 0 and p.fallback:
                cand = decode_cells(confidence[:1], position[:1], 0.0)[:1]
            cand = suppress_nearby(cand, p.nms_radius_px, p.max_candidates)
            cand[:, :2] = from_input_pixels(cand[:, :2], size) + (x0, y0)
        else:
            cand = decode_cells(confidence, position, p.proposal_threshold)
            if len(cand) == 0:
                cand = decode_cells(confidence[:1], position[:1], 0.0)[:1]
            cand = suppress_nearby(cand, p.nms_radius_px, p.proposals)
            cand[:, :2] = from_input_pixels(cand[:, :2], size)
            picture = as_float if self.refiner.channels == self.channels else image_to_float(image, self.refiner.channels)
            lines = None  # the view's line map (`line_skeleton`), built once for both kinds of line proposals
            if p.thread_points:
                from .ridge_ends import LONGEST_LINES, line_skeleton, thread_path_points

                # all the lines the line-end fallback may look at (thread_points takes the longest two)
                lines = line_skeleton(self.gray_of(image, picture), longest=LONGEST_LINES)
                points = thread_path_points(None, lines=lines)
                cand = np.vstack([cand, np.column_stack([points, np.full(len(points), p.thread_prior)])])
            cand = self.refiner.refine(picture, cand, prior_weight=p.proposal_weight)
            # two proposals refined onto the same tip are one candidate
            cand = suppress_nearby(cand, self.nms_px(size[0]))
            cand[:, :2] += (x0, y0)
            if ctx is not None and ctx.view in ("left", "right"):
                # for `reconcile`: the picture (the stereo search), every refined candidate and
                # the line map (the line-end fallback; None where thread_points is off)
                self._seen[ctx.view] = SeenView(picture, (x0, y0), cand.copy(), lines)
            cand = self.choose(cand)
        if ctx is not None:
            ctx.log("cells_confidence", confidence.max(axis=0).astype(np.float32))
        return cand

    @staticmethod
    def gray_of(image: np.ndarray, picture: np.ndarray) -> np.ndarray:
        """``to_gray(image)``, from ``picture`` (``image_to_float(image, c)``, already scaled to
        [0, 1]) where that is the image's own channels: the same values without converting again."""
        if picture.ndim == 2:
            return picture
        if np.asarray(image).ndim == 3 and picture.dtype == np.float32:
            return cv2.cvtColor(picture, cv2.COLOR_BGR2GRAY)
        return to_gray(image)

    def choose(self, refined: np.ndarray) -> np.ndarray:
        """The candidates a view reports from its refined ones (N, 3) (x, y, the refiner's
        probability), best first: with ``one_tip`` each one's probability of being the view's one
        tip (`one_tip_posterior`), those below the threshold dropped (the best kept with
        ``fallback``), at most ``max_candidates``."""
        p = self.params
        cand = np.asarray(refined, np.float64).reshape(-1, 3).copy()
        cand = cand[np.argsort(-cand[:, 2], kind="stable")]
        if p.one_tip:
            cand[:, 2] = one_tip_posterior(cand[:, 2])
        kept = cand[cand[:, 2] >= self.threshold]
        return (kept if len(kept) or not p.fallback else cand[:1])[: p.max_candidates]

    def reconcile(self, outputs: dict[str, dict[str, Any]], ctx: StageContext) -> dict[str, dict[str, Any]]:
        """The stereo reconciliation (`Detector.reconcile`), after two steps that use both views
        (with ``refine``, `weigh_and_search`): every refined candidate is weighed by the other
        view's support for it (``stereo_weight``, `stereo_support`) and each view's candidates
        chosen again; then, when one view's best candidate is confident and the other view has no
        confident candidate on its rectified row, the refiner looks along that row in the other
        view (``stereo_search``). When the tips chosen are still in doubt (`tips_in_doubt`), the
        ends of the longest lines in each view join its refined candidates (``ridge_fallback``,
        `with_line_ends`) and all of it is done once more; that choice stands if its tips are
        not in doubt at ``ridge_accept``. Tips left on different rows are paired along them
        (``row_pairing``, `pair_on_rows`)."""
        try:
            if self.refiner is not None and all(v in self._seen for v in ("left", "right")):
                refined = {v: self._seen[v].refined for v in ("left", "right")}
                chosen = super().reconcile(self.weigh_and_search(outputs, refined, ctx), ctx)
                if self.params.ridge_fallback and self.tips_in_doubt(chosen):
                    refined = {v: self.with_line_ends(v, refined[v]) for v in ("left", "right")}
                    again = super().reconcile(self.weigh_and_search(outputs, refined, ctx), ctx)
                    # the line ends are many and the refiner takes some for tips: only a
                    # confident pair on one row replaces the first choice
                    if not self.tips_in_doubt(again, level=max(self.threshold, self.params.ridge_accept)):
                        chosen = again
                if self.params.row_pairing and self.rows_disagree(chosen):
                    chosen = self.pair_on_rows(chosen)
                if self.params.alternatives:
                    chosen = self.with_alternatives(chosen, refined)
                return chosen
        finally:
            self._seen = {}
        return super().reconcile(outputs, ctx)

    def weigh_and_search(self, outputs: dict[str, dict[str, Any]], refined: dict[str, np.ndarray], ctx: StageContext) -> dict[str, dict[str, Any]]:
        """Each view's candidates chosen from its ``refined`` ones weighed by the other view's
        support (`_choose_both`), then with ``stereo_search`` the search along the row of a view
        sure of its tip in the other view (`search_row`), a find joining that view's refined
        candidates before they are weighed and chosen again. ``refined`` is not changed."""
        refined = dict(refined)
        outputs = self._choose_both(outputs, refined, ctx)
        if self.params.stereo_search:
            for view, other in (("left", "right"), ("right", "left")):
                found = self.search_row(outputs[view]["candidates"], outputs[other]["candidates"], other)
                if found is not None:
                    # the find competes with all of that view's refined candidates
                    refined[other] = merge_candidates(refined[other], found[None], self.params.nms_radius_px)
                    outputs = self._choose_both(outputs, refined, ctx)
        return outputs

    def tips_in_doubt(self, outputs: dict[str, dict[str, Any]], level: float | None = None) -> bool:
        """Whether the reconciled tips are in doubt: a view's best candidate below ``level`` (the
        threshold by default; or none), or the two tips on rectified rows farther apart than
        ``stereo_row_tolerance_px``."""
        level = self.threshold if level is None else level
        best = [np.asarray(outputs[v]["candidates"], np.float64).reshape(-1, 3) for v in ("left", "right")]
        if any(len(b) == 0 or b[0, 2] < level for b in best):
            return True
        return self.rows_disagree(outputs)

    def with_alternatives(self, outputs: dict[str, dict[str, Any]], refined: dict[str, np.ndarray]) -> dict[str, dict[str, Any]]:
        """``outputs`` with each view's ``alternatives`` (K, 2) and ``alternatives_below_mm``: row k of
        the two views is the k-th other tip pair to trace from (`alternative_pairs`), for the runner
        (`Runner.run`), when the chosen pair's run fails or gives a short thread."""
        radius = self.nms_px(max(self._seen[v].picture.shape[1] for v in ("left", "right")))
        pairs = alternative_pairs(refined["left"], refined["right"], outputs["left"]["tip"], outputs["right"]["tip"],
                                  tolerance=self.params.stereo_row_tolerance_px, apart_px=radius,
                                  limit=self.params.alternatives, min_product=self.params.alternatives_min)
        out = dict(outputs)
        for k, view in enumerate(("left", "right")):
            out[view] = {**outputs[view], "alternatives": np.array([pair[k] for pair in pairs], np.float64).reshape(-1, 2),
                         "alternatives_below_mm": float(self.params.alternatives_below_mm)}
        return out

    def nms_px(self, width: int) -> float:
        """``nms_radius_px`` (given at 640x480) in the pixels of a picture ``width`` wide."""
        return self.params.nms_radius_px * width / INPUT_SIZE[0]

    def rows_disagree(self, outputs: dict[str, dict[str, Any]]) -> bool:
        """Whether the two tips lie on rectified rows farther apart than ``stereo_row_tolerance_px``."""
        return bool(abs(float(outputs["left"]["tip"][1]) - float(outputs["right"]["tip"][1])) > self.params.stereo_row_tolerance_px)

    def pair_on_rows(self, outputs: dict[str, dict[str, Any]]) -> dict[str, dict[str, Any]]:
        """The last resort for tips on different rectified rows: for each view's tip, the best
        point the refiner finds along its row in the other view (`look_along_row`, from
        ``row_pairing_min``, below the threshold too); of the two pairs the one with the higher product of the views'
        probabilities (the tip's reported confidence times the find's) replaces the other
        view's tip, the find put first among its candidates. Where neither look finds a point
        on the row, the outputs are returned as they are."""
        best = None
        for view, other in (("left", "right"), ("right", "left")):
            given = np.asarray(outputs[view]["candidates"], np.float64).reshape(-1, 3)
            if len(given) == 0:
                continue
            found = self.look_along_row(given[0, :2], other, level=self.params.row_pairing_min)
            if found is not None and (best is None or given[0, 2] * found[2] > best[0]):
                best = (given[0, 2] * found[2], other, found)
        if best is None:
            return outputs
        _, other, found = best
        others = np.asarray(outputs[other]["candidates"], np.float64).reshape(-1, 3)
        far = np.hypot(*(others[:, :2] - found[:2]).T) > self.params.nms_radius_px if len(others) else np.zeros(0, bool)
        out = dict(outputs)
        out[other] = {**outputs[other], "candidates": np.vstack([found[None], others[far]]), "tip": found[:2].copy()}
        return out

    def with_line_ends(self, view: str, refined: np.ndarray) -> np.ndarray:
        """``refined`` (N, 3) with the view's line ends (`ridge_end_points` on the picture the
        refiner saw) that lie farther than 16 px from every candidate, refined and weighed as a
        proposal of confidence ``ridge_prior``; best first, near duplicates merged."""
        from .ridge_ends import ridge_end_points

        picture, (x0, y0), _, lines = self._seen[view]
        ends = ridge_end_points(None if lines is not None else to_gray(picture), lines=lines)
        refined = np.asarray(refined, np.float64).reshape(-1, 3)
        if len(ends) and len(refined):
            local = refined[:, :2] - (x0, y0)
            ends = ends[np.min(np.hypot(ends[:, None, 0] - local[None, :, 0], ends[:, None, 1] - local[None, :, 1]), axis=1) > 16]
        if len(ends) == 0:
            return refined
        found = self.refiner.refine(picture, np.column_stack([ends, np.full(len(ends), self.params.ridge_prior)]),
                                    prior_weight=self.params.proposal_weight)
        found[:, :2] += (x0, y0)
        return merge_candidates(refined, found, self.nms_px(picture.shape[1]))

    def _choose_both(self, outputs: dict[str, dict[str, Any]], refined: dict[str, np.ndarray], ctx: StageContext) -> dict[str, dict[str, Any]]:
        """Each view's candidates chosen (`choose`) from its refined ones weighed by the other
        view's support (``stereo_weight``); the tips are each view's best. Without ``fallback`` a
        view may be left with none (a competitor gained): a `ReconstructionError`, as in `run`."""
        support = stereo_support(refined["left"], refined["right"], self.params.stereo_row_tolerance_px)
        out = dict(outputs)
        for view, backing in zip(("left", "right"), support):
            weighed = refined[view].copy()
            weighed[:, 2] = weigh_by_support(weighed[:, 2], backing, self.params.stereo_weight)
            cand = self.choose(weighed)
            if len(cand) == 0:
                raise ReconstructionError("no tip candidate found after the stereo weighing", stage=ctx.stage, view=view)
            out[view] = {**outputs[view], "candidates": cand, "tip": cand[0, :2].copy()}
        return out

    def search_row(self, given: np.ndarray, others: np.ndarray, other: str) -> np.ndarray | None:
        """The other view's tip (x, y, confidence) on the row of ``given``'s best, or None."""
        tol = self.params.stereo_row_tolerance_px
        seen = self._seen.get(other)
        given = np.asarray(given, np.float64).reshape(-1, 3)
        others = np.asarray(others, np.float64).reshape(-1, 3)
        if seen is None or len(given) == 0 or given[0, 2] < self.threshold:
            return None
        x, y = given[0, :2]
        if np.any((others[:, 2] >= self.threshold) & (np.abs(others[:, 1] - y) <= tol)):
            return None
        best = self.look_along_row((x, y), other, level=self.threshold)
        if best is None:
            return None
        if len(others) and np.min(np.hypot(*(others[:, :2] - best[:2]).T)) <= self.params.nms_radius_px:
            return None  # already a candidate there
        return best

    def look_along_row(self, point: Any, other: str, level: float = 0.0) -> np.ndarray | None:
        """The refiner's best point (x, y, probability) along the rectified row of ``point`` in
        the ``other`` view, on the side the disparity allows, looking every ``search_step_px``:
        the refined looks still within ``stereo_row_tolerance_px`` of the row, inside the picture
        the refiner saw and reaching ``level``, the most probable (the nearest the row of
        equals); None where there is none, or the other view was not seen."""
        seen = self._seen.get(other)
        if seen is None:
            return None
        x, y = (float(v) for v in point)
        picture, (x0, y0) = seen.picture, seen.origin
        width = picture.shape[1]
        # disparity x_left - x_right > 0: the right view's tip lies left of the left view's
        lo, hi = (x0, x) if other == "right" else (x, x0 + width - 1)
        xs = np.arange(lo, hi + 1e-9, self.params.search_step_px)
        if len(xs) == 0:
            return None
        points = np.column_stack([xs - x0, np.full(len(xs), y - y0), np.zeros(len(xs))])
        refined = self.refiner.refine(picture, points)
        inside = (refined[:, 0] >= 0) & (refined[:, 0] <= width - 1) & (refined[:, 1] >= 0) & (refined[:, 1] <= picture.shape[0] - 1)
        refined[:, :2] += (x0, y0)
        ok = np.flatnonzero(inside & (refined[:, 2] >= level) & (np.abs(refined[:, 1] - y) <= self.params.stereo_row_tolerance_px))
        if len(ok) == 0:
            return None
        order = np.lexsort((np.abs(refined[ok, 1] - y), -refined[ok, 2]))
        return refined[ok[order[0]]]


def alternative_pairs(left: np.ndarray, right: np.ndarray, tip_left: Any, tip_right: Any, *, tolerance: float, apart_px: float,
                      limit: int, min_product: float) -> list[tuple[np.ndarray, np.ndarray]]:
    """Up to ``limit`` tip pairs (left (x, y), right (x, y)) other than the chosen one: a candidate of
    each view (``left``, ``right``: (N, 3) x, y, probability) on rectified rows at most
    ``tolerance`` apart with a positive disparity, by the product of their probabilities (at least
    ``min_product``), each pair farther than ``apart_px`` from the chosen pair (``tip_left``,
    ``tip_right``) and from every pair before it in at least one view."""
    left = np.asarray(left, np.float64).reshape(-1, 3)
    right = np.asarray(right, np.float64).reshape(-1, 3)
    if limit <= 0 or len(left) == 0 or len(right) == 0:
        return []
    product = left[:, None, 2] * right[None, :, 2]
    ok = (np.abs(left[:, None, 1] - right[None, :, 1]) <= tolerance) & (left[:, None, 0] - right[None, :, 0] > 0) & (product >= min_product)
    taken: list[tuple[np.ndarray, np.ndarray]] = [(np.asarray(tip_left, np.float64)[:2], np.asarray(tip_right, np.float64)[:2])]
    for flat in np.argsort(-np.where(ok, product, -1.0), axis=None, kind="stable"):
        i, j = np.unravel_index(int(flat), product.shape)
        if not ok[i, j] or len(taken) > limit:
            break
        pair = (left[i, :2], right[j, :2])
        if any(np.hypot(*(pair[0] - a)) <= apart_px and np.hypot(*(pair[1] - b)) <= apart_px for a, b in taken):
            continue  # the same pair as one taken
        taken.append(pair)
    return taken[1:]


def load_session(path: str | os.PathLike, threads: int = 1) -> tuple[Any, int, dict[str, str]]:
    """An onnxruntime session for a tip model, its input channel count and its metadata.

    Raises `UsageError` when the file is missing or is not a tip model of this format.
    """
    path = Path(path)
    hint = " (the bundled model is missing: reinstall suturekit, or train one with `suturekit train`)" if path == BUNDLED_MODEL else ""
    session = open_session(path, threads, f"LSTM tip model not found{hint}")
    inputs, outputs = session.get_inputs(), session.get_outputs()
    shape = inputs[0].shape if len(inputs) == 1 else None
    if shape is None or len(shape) != 4 or shape[1] not in (1, 3) or tuple(shape[2:]) != (INPUT_SIZE[1], INPUT_SIZE[0]) or len(outputs) != 2:
        raise UsageError(
            f"{path}: not a suturekit tip model (expected one input (B, 1|3, {INPUT_SIZE[1]}, {INPUT_SIZE[0]}) and outputs "
            f"confidence, position; got inputs {[i.shape for i in inputs]})"
        )
    metadata = dict(session.get_modelmeta().custom_metadata_map)
    return session, int(shape[1]), metadata


def model_threshold(metadata: dict[str, str], default: float = DEFAULT_THRESHOLD) -> float:
    """The confidence threshold a model file recommends (metadata ``threshold``), else ``default``."""
    try:
        value = float(metadata.get("threshold", default))
    except ValueError:
        return default
    return value if 0.0 < value < 1.0 else default


@hookimpl
def suturekit_register_plugins(register: Any) -> None:
    register(LSTMDetector)
