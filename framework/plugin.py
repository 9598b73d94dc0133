"""The plugin contract: one base class per kind, so plugins of a kind are interchangeable.

A plugin is a thin adapter over pure numpy functions. It declares

- ``name``: how a pipeline TOML names it (``plugin = "frangi"``);
- ``Params``: a frozen pydantic model (``extra="forbid"``), every field with a default, bounds
  where they make sense and a ``description``;
- ``__init__(params)``: one-time setup (load a model once);
- ``run(inputs, ctx) -> dict``: takes the declared ``inputs`` (a dict of values) and returns
  every declared output.

The kind base classes below fix ``inputs`` and ``outputs`` (names, types, default wiring); a plugin
only sets ``name``, ``Params`` and implements the kind's method. Per-view kinds run once for each
camera on the RECTIFIED image; the stereo kind (matcher) receives both views at once.

Plugins never log their outputs (the runner does); extra intermediates go through ``ctx.log``.
"""
from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any, ClassVar, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

from .types import FIELD, IMAGE, MASK, POINT2, POINTS2, SCALAR, SCORED_POINTS2, DataType

KINDS = ("detector", "filter", "solver", "tracer", "matcher")


class Params(BaseModel):
    """Base of every plugin's parameters: frozen, unknown keys rejected."""

    model_config = ConfigDict(frozen=True, extra="forbid")


@dataclass(frozen=True)
class Input:
    """A declared input. ``source`` is the default wiring, ``"<kind>.<output>"`` (the unique stage
    of that kind in the pipeline) or ``"input.image"`` (the view's rectified image)."""

    type: DataType
    source: str
    doc: str
    optional: bool = False


@dataclass(frozen=True)
class Output:
    type: DataType
    doc: str


@dataclass
class StageContext:
    """What a running stage may use besides its inputs.

    ``view`` is ``"left"`` or ``"right"`` for per-view stages, None for stereo ones;
    ``rectification`` maps points between original and rectified pixels
    (`suturekit.framework.stereo.Rectification`); ``rng`` is seeded from the run's seed, the stage
    and the view, so results are deterministic.
    """

    stage: str
    view: str | None
    rng: np.random.Generator
    rectification: Any = None
    image_shape: tuple[int, int] | None = None  # (height, width) of the rectified image
    _logger: Callable[[str, Any], None] | None = field(default=None, repr=False)

    def log(self, name: str, value: Any, *, view: str | None = None) -> None:
        """Log an extra intermediate under this stage (``<view>/<stage>/<name>``). ``view``: the
        view a value logged from a step over both views (`Plugin.reconcile`) belongs to."""
        if self._logger is None:
            return
        if view is None:
            self._logger(name, value)
        else:
            self._logger(name, value, view)


class Plugin(ABC):
    """Base of all plugins. Subclass a kind base (`Detector`, `Filter`, ...), not this."""

    kind: ClassVar[str]
    name: ClassVar[str]
    per_view: ClassVar[bool] = True
    Params: ClassVar[type[Params]] = Params
    inputs: ClassVar[Mapping[str, Input]] = {}
    outputs: ClassVar[Mapping[str, Output]] = {}

    def __init__(self, params: Params | None = None) -> None:
        self.params = params if params is not None else self.Params()

    @abstractmethod
    def run(self, inputs: dict[str, Any], ctx: StageContext) -> dict[str, Any]:
        """Compute every declared output from the declared inputs."""

    def reconcile(self, outputs: dict[str, dict[str, Any]], ctx: StageContext) -> dict[str, dict[str, Any]]:
        """After a per-view stage ran on both views: a chance to make them agree.

        ``outputs`` is ``{"left": {...}, "right": {...}}``; return the same shape. The default
        keeps them as they are.
        """
        return outputs

    @property
    def reconciles(self) -> bool:
        """Whether `reconcile` may change anything, so the runner must wait for both views after
        this stage (by default: whether the class overrides it)."""
        return type(self).reconcile is not Plugin.reconcile

    @classmethod
    def describe(cls) -> str:
        doc = (cls.__doc__ or "").strip().splitlines()
        return doc[0] if doc else ""


# --------------------------------------------------------------------------------------- detector
class DetectorParams(Params):
    stereo_row_tolerance_px: float = Field(
        4.0, gt=0, description="candidates of the two views count as one tip when their rectified rows differ by at most this"
    )


class Detector(Plugin):
    """Finds the thread's free end (the tip) in one view.

    Implement ``detect(image, ctx) -> (N, 3) array of (x, y, confidence)`` in rectified pixels,
    best first. The chosen tip is the best candidate, or after both views ran, the pair of
    candidates that best satisfies the epipolar constraint (same rectified row).
    """

    kind = "detector"
    Params = DetectorParams
    inputs = {"image": Input(IMAGE, "input.image", "the rectified image")}
    outputs = {
        "tip": Output(POINT2, "the chosen tip (x, y), rectified pixels"),
        "candidates": Output(SCORED_POINTS2, "every candidate (x, y, confidence), best first"),
    }

    @abstractmethod
    def detect(self, image: np.ndarray, ctx: StageContext) -> np.ndarray:
        """Return tip candidates (N, 3) as (x, y, confidence), best first; N may be 0."""

    def run(self, inputs: dict[str, Any], ctx: StageContext) -> dict[str, Any]:
        from .errors import ReconstructionError

        candidates = np.asarray(self.detect(inputs["image"], ctx), dtype=np.float64).reshape(-1, 3)
        if len(candidates) == 0:
            raise ReconstructionError("no tip candidate found", stage=ctx.stage, view=ctx.view or "")
        order = np.argsort(-candidates[:, 2], kind="stable")
        candidates = candidates[order]
        return {"tip": candidates[0, :2].copy(), "candidates": candidates}

    def reconcile(self, outputs: dict[str, dict[str, Any]], ctx: StageContext) -> dict[str, dict[str, Any]]:
        left, right = outputs["left"]["candidates"], outputs["right"]["candidates"]
        tol = self.params.stereo_row_tolerance_px  # type: ignore[attr-defined]
        if abs(left[0, 1] - right[0, 1]) <= tol:
            return outputs
        # The best-scoring pair among those on the same rectified row (and with the right point
        # to the left of the left point: positive disparity).
        dy = np.abs(left[:, None, 1] - right[None, :, 1])
        ok = (dy <= tol) & (left[:, None, 0] - right[None, :, 0] > 0)
        if not ok.any():
            return outputs
        score = np.where(ok, left[:, None, 2] * right[None, :, 2], -np.inf)
        i, j = np.unravel_index(int(np.argmax(score)), score.shape)
        outputs["left"]["tip"] = left[i, :2].copy()
        outputs["right"]["tip"] = right[j, :2].copy()
        return outputs


# ----------------------------------------------------------------------------------------- filter
class FilterParams(Params):
    """Parameters every filter shares: the mask threshold and the potential (eq. 9-10)."""

    sigmas: tuple[float, ...] = Field((1.0, 2.0, 3.0, 4.0), min_length=1, description="scales σᵢ in pixels (eq. 3-5)")
    polarity: Literal["dark", "bright", "auto", "local"] = Field(
        "dark",
        description="dark thread on bright background, the opposite, decided near the tip (auto), or per pixel (local: from the thread's level at the tip against each pixel's neighbourhood, for a thread that crosses highlights or shadows)",
    )
    grey: Literal["luma", "contrast"] = Field(
        "luma",
        description="grey conversion: luma (the paper's), or the colour direction that separates the thread at the tip from its background (needs polarity='auto' or 'local')",
    )
    threshold: float = Field(0.05, ge=0, le=1, description="response above this is thread in the binary mask")
    potential: Literal["boundary", "ridge"] = Field("ridge", description="eq. 10 as printed (boundary, from |∇T|) or from T itself (ridge)")
    s: float = Field(10.0, gt=0, description="potential gain s (eq. 10)")
    xi: float = Field(0.1, gt=0, description="potential offset ξ (eq. 10)")
    @model_validator(mode="after")
    def _contrast_needs_auto(self) -> FilterParams:
        if self.grey == "contrast" and self.polarity not in ("auto", "local"):
            raise ValueError("grey='contrast' makes the thread the bright side at the tip: set polarity = 'auto' or 'local'")
        return self

    w: float = Field(0.1, ge=0, description="constant cost w added to the potential (eq. 9); see suturekit.framework.potential for the defaults")
    highlight_bridge: float = Field(
        0.0, ge=0, le=1,
        description="inside specular highlights (`imageops.highlight_mask`: every channel clipped at highlight_level of full scale) the response is raised to at least this: the glare hides a thread that passes under it, and with 0 the front must go round it or stop there; at 0.3 it crosses a highlight at about a tenth of the thread's speed, so the trace bridges it (0: off)",
    )
    highlight_level: float = Field(0.96, gt=0, le=1, description="with highlight_bridge: the fraction of full scale every channel of a highlight pixel reaches (0.96: 245 of 255)")
    highlight_min_area_px: int = Field(0, ge=0, description="with highlight_bridge: highlights of fewer pixels are left as they are (0: every one)")
    highlight_grow_px: int = Field(2, ge=0, le=20, description="with highlight_bridge: the highlights are grown by this much (their blurred rim)")
    highlight_dark_min_area_px: int = Field(0, ge=0, description="with highlight_dark: only highlights of at least this many pixels (a band a thread crosses, not the speckles of wet tissue)")
    highlight_dark: bool = Field(
        False,
        description="with highlight_bridge: inside the highlights the response is at least a dark line's in luma (a thread that crosses the glare is darker than it, whatever its colour; in the contrast grey its contrast there can vanish)",
    )
    pale_dark: bool = Field(
        False,
        description="inside pale patches (`imageops.pale_mask`: fat that did not clip; wide, bright, unsaturated regions of at least pale_min_area_px) the response is at least a dark line's in luma, in each patch that is not glare, is clearly lighter than the thread at the tip (pale_thread_ratio), reads past the thread in the filter's grey (pale_flip) and does not lie under the tip: a thread that crosses fat is darker than it, and in the contrast grey (read against red tissue) its polarity flips there",
    )
    pale_ratio: float = Field(2.0, gt=1, description="with pale_dark: a pale pixel's least channel is at least this times the image's median least channel")
    pale_saturation: float = Field(0.45, gt=0, le=1, description="with pale_dark: a pale pixel's saturation (max - min) / max is below this")
    pale_open_px: int = Field(5, ge=1, le=30, description="with pale_dark: the pale pixels opened and closed at half resolution by a square of side pale_open_px, made odd (2 pale_open_px px at full resolution: a thread narrower than that is no patch)")
    pale_min_area_px: int = Field(500, ge=0, description="with pale_dark: only pale patches of at least this many pixels")
    pale_thread_ratio: float = Field(0.85, gt=0, le=1, description="with pale_dark: only patches whose median luma the thread's at the tip is below this fraction of (a thread nearly as light as the fat shows no dark line there)")
    pale_flip: float = Field(0.2, ge=0, description="with pale_dark and a grey of known thread level (grey='contrast'): only patches that read past the thread's level in that grey, away from its background, by at least this fraction of the thread's contrast at the tip (the thread's polarity flipped on them; where the patch reads as background the grey shows the thread already)")
    pale_inset_px: int = Field(2, ge=0, le=20, description="with pale_dark: the patches shrunk by this much (the dark side of their rim, the red just outside, is no line)")
    thread_grounds: bool = Field(
        False,
        description="with stereo_colour: the ground the thread runs over (a band round the mask's component at each tip, both views pooled, `imageops.ground_beside`) joins the tips' backgrounds where it is another ground and the thread's reading is clear (`imageops.beside_is_another_ground`), and both views are filtered again against all of them (`imageops.both_grounds_gray`): a tip that lies on a patch of another ground (fat, a cavity) than the one the thread runs over",
    )
    stereo_colour: bool = Field(
        True,
        description="with grey='contrast': the two views' thread colours at the tip are compared, and where their directions from the background disagree (one view read a shadow, a crease or a highlight) the reading that shows a line ending at the tip more clearly in both views is used in both (`stereo_thread_colour`); off: each view its own",
    )
    stereo_grounds: Literal["own", "both"] = Field(
        "own",
        description="with stereo_colour, where the views' readings disagree: 'own' shows the chosen thread colour against each view's own background at its tip; 'both' against both views' backgrounds at once where they are different grounds (`imageops.distinct_grounds`), the lesser of the two contrasts at each pixel (`imageops.both_grounds_gray`): a tip that lies on a patch of another ground in one view (a dark cavity) makes the thread brighter than that ground only, and the thread crosses the other one too",
    )


class Filter(Plugin):
    """Enhances curvilinear structure (Section III) and builds the solver's potential (eq. 9-10).

    Implement ``enhance(gray, polarity) -> (response in [0, 1] float32, best scale float32)``
    where ``gray`` is float32 in [0, 1] and polarity is "dark" or "bright" (never "auto").
    """

    kind = "filter"
    Params = FilterParams
    inputs = {
        "image": Input(IMAGE, "input.image", "the rectified image"),
        "tip": Input(POINT2, "detector.tip", "the tip, for polarity='auto'", optional=True),
    }
    outputs = {
        "response": Output(FIELD, "vesselness T in [0, 1] (eq. 8)"),
        "mask": Output(MASK, "response > threshold"),
        "scale": Output(FIELD, "the σ that gave the maximum per pixel"),
        "potential": Output(FIELD, "the potential P̃ = P + w (eq. 9-10); speed = 1/P̃"),
        "black_likeness": Output(
            SCALAR, "how much a black spot looks like the thread in the grey filtered: its contrast against the thread's background at the tip, a multiple of the thread's own (`imageops.black_likeness`; grey='contrast' only, NaN otherwise)"
        ),
    }

    @abstractmethod
    def enhance(self, gray: np.ndarray, polarity: str) -> tuple[np.ndarray, np.ndarray]:
        """Return (response in [0, 1], best scale) for a float32 grey image in [0, 1]."""

    def enhance_thread(
        self, gray: np.ndarray, polarity: str, contrast: float | None, box: tuple[int, int, int, int] | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """`enhance` for a thread whose contrast at the tip is known (``contrast``: its grey
        level against the background there, in the grey image's units; None when unknown). A
        filter whose sensitivity should follow the thread's own contrast overrides this; the
        default ignores it. ``box`` (x0, y0, x1, y1): only the pixels inside it are used (the
        rest of a rectified view is replicated border, zeroed after), so a filter may compute
        only those and give 0 elsewhere; the default computes the whole image."""
        return self.enhance(gray, polarity)

    def enhance_local(
        self, gray: np.ndarray, dark: np.ndarray, contrast: float | None = None, box: tuple[int, int, int, int] | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """The response with a polarity per pixel (``dark``: HxW bool, True where the thread would
        be dark; ``contrast`` and ``box`` as for `enhance_thread`). This default runs
        `enhance_thread` for each polarity and keeps, at each pixel, the one asked for; the
        Hessian filters override it to do both in one pass."""
        response_dark, scale_dark = self.enhance_thread(gray, "dark", contrast, box)
        response_bright, scale_bright = self.enhance_thread(gray, "bright", contrast, box)
        return np.where(dark, response_dark, response_bright), np.where(dark, scale_dark, scale_bright)

    def run(self, inputs: dict[str, Any], ctx: StageContext) -> dict[str, Any]:
        from .imageops import tip_colours

        p = self.params
        image, tip = inputs["image"], inputs.get("tip")
        # On a rectified view only the pixels that show the original image count (no thread in
        # the replicated border's streaks): the filter may compute just their box.
        rect, view = getattr(ctx, "rectification", None), getattr(ctx, "view", None)
        valid, box = None, None
        if rect is not None and view is not None and hasattr(rect, "valid_mask"):
            valid = rect.valid_mask(view)
            if valid.shape == image.shape[:2]:
                box = rect.valid_box(view) if hasattr(rect, "valid_box") else None
            else:
                valid = None
        colours = None
        seen = self.__dict__.setdefault("_seen", {})
        if p.grey == "contrast" and p.stereo_colour and tip is not None and view is not None:  # type: ignore[attr-defined]
            # kept for `reconcile`, which may filter this view again with the other's colour
            colours = tip_colours(image, tip)
            seen[view] = (image, tip, valid, box, colours)
        elif view is not None:
            seen.pop(view, None)  # nothing of an earlier pair's
        plain: dict[str, Any] = {}
        out = self._filter(image, tip, valid, box, ctx.log if ctx is not None else (lambda name, value: None), colours=colours, plain=plain)
        if view is not None:
            # the mask before the pale patches were raised, for the ground beside the thread (`reconcile`)
            self.__dict__.setdefault("_plain_masks", {})[view] = plain.get("mask", out["mask"])
            self.__dict__.setdefault("_pale", {})[view] = plain.get("pale")  # the same in a second filtering
        return out

    @property
    def reconciles(self) -> bool:
        return self.params.grey == "contrast" and self.params.stereo_colour  # type: ignore[attr-defined]

    def reconcile(self, outputs: dict[str, dict[str, Any]], ctx: StageContext) -> dict[str, dict[str, Any]]:
        """With ``stereo_colour`` (grey='contrast'): where the two views read the thread's colour
        at the tip differently (`stereo_thread_colour`), the view whose reading lost is filtered
        again with the other's; with ``stereo_grounds`` 'both', where the two tips' backgrounds
        are different grounds (`distinct_grounds`), both views are filtered again with the chosen
        colour against both grounds (`both_grounds_gray`); with ``thread_grounds``, where the
        ground beside the thread's first response is another (`ground_beside`,
        `beside_is_another_ground`), it joins them and both views are filtered again."""
        from .imageops import beside_is_another_ground, distinct_grounds, ground_beside, stereo_thread_colour, tips_read_clearly

        try:
            seen = self.__dict__.get("_seen", {})  # each view's image, tip and reading (`run`)
            if set(seen) != {"left", "right"} or seen["left"][4] is None or seen["right"][4] is None:
                return outputs
            found = {v: seen[v][4] for v in seen}
            thread = stereo_thread_colour(found, {v: seen[v][1] for v in seen})
            threads = {v: (found[v].thread if thread is None else thread) for v in ("left", "right")}
            grounds = None  # each view's own background
            if thread is not None and self.params.stereo_grounds == "both":  # type: ignore[attr-defined]
                both = [found[v].background for v in ("left", "right")]
                grounds = {v: both for v in ("left", "right")} if distinct_grounds(thread, both) else None
            if self.params.thread_grounds:  # type: ignore[attr-defined]
                own = grounds or {v: [found[v].background] for v in ("left", "right")}
                beside = None
                if tips_read_clearly(found, threads):  # the cheap gates first
                    masks = self.__dict__.get("_plain_masks", {})
                    beside = ground_beside([(seen[v][4].colour, masks.get(v, outputs[v]["mask"]), seen[v][1], seen[v][2]) for v in ("left", "right")])
                if beside_is_another_ground(found, threads, own, beside):
                    grounds = {v: [*own[v], beside] for v in ("left", "right")}
                    ctx.log("thread_ground", np.asarray(beside, np.float32))
            if thread is None and grounds is None:
                return outputs
            out = dict(outputs)
            for view in ("left", "right"):
                if grounds is None and np.array_equal(threads[view], found[view].thread):
                    continue
                image, tip, valid, box, colours = seen[view]
                out[view] = self._filter(image, tip, valid, box, lambda name, value, v=view: ctx.log(name, value, view=v),
                                         thread=threads[view], colours=colours, grounds=None if grounds is None else grounds[view],
                                         plain={"pale": self.__dict__.get("_pale", {}).get(view)})
                if not np.array_equal(threads[view], found[view].thread):
                    ctx.log("colour_from_other_view", np.asarray(threads[view], np.float32), view=view)
            return out
        finally:
            self._seen = {}
            self._plain_masks = {}
            self._pale = {}

    def _glare(self, image: np.ndarray, box: Any, min_area: int | None = None) -> np.ndarray:
        """`highlight_mask` of ``image`` (HxW bool), computed in the filter's ``box`` only (with
        the growth's reach around it: the response outside the box is 0 anyway); highlights
        are counted for ``highlight_min_area_px`` within that window."""
        from .imageops import check_box, highlight_mask

        p = self.params
        area = p.highlight_min_area_px if min_area is None else max(min_area, p.highlight_min_area_px)  # type: ignore[attr-defined]
        args = (p.highlight_level, area, p.highlight_grow_px)  # type: ignore[attr-defined]
        if box is None:
            return highlight_mask(image, *args)
        x0, y0, x1, y1 = check_box(box, image.shape)
        reach = int(p.highlight_grow_px)  # type: ignore[attr-defined]
        height, width = image.shape[:2]
        wx0, wy0, wx1, wy1 = max(x0 - reach, 0), max(y0 - reach, 0), min(x1 + reach, width), min(y1 + reach, height)
        glare = np.zeros((height, width), dtype=bool)
        window = highlight_mask(image[wy0:wy1, wx0:wx1], *args)
        glare[y0:y1, x0:x1] = window[y0 - wy0 : y1 - wy0, x0 - wx0 : x1 - wx0]
        return glare

    def _pale_patches(self, image: np.ndarray, valid: np.ndarray | None, box: Any, tip: Any = None) -> np.ndarray:
        """The pale patches of ``image`` (`imageops.pale_mask` in the filter's ``box``, inside
        ``valid``), HxW bool, but for the one under the ``tip``: the thread's grey was read
        against it there."""
        from .imageops import check_box, component_at, pale_mask

        p = self.params
        pale = np.zeros(np.shape(image)[:2], bool)
        if np.ndim(image) != 3:
            return pale
        x0, y0, x1, y1 = check_box(box, image.shape) if box is not None else (0, 0, image.shape[1], image.shape[0])
        pale[y0:y1, x0:x1] = pale_mask(image[y0:y1, x0:x1], ratio=p.pale_ratio, saturation=p.pale_saturation,  # type: ignore[attr-defined]
                                       open_px=p.pale_open_px, min_area_px=p.pale_min_area_px, grow_px=-p.pale_inset_px)  # type: ignore[attr-defined]
        if valid is not None:
            pale &= valid
        under_tip = component_at(pale, tip, reach=2) if tip is not None and pale.any() else None
        if under_tip is not None:
            pixels, x0, y0 = under_tip
            pale[y0 : y0 + pixels.shape[0], x0 : x0 + pixels.shape[1]] &= ~pixels
        return pale

    def _pale_dark(self, image: np.ndarray, luma: np.ndarray | None, response: np.ndarray, contrast: Any, pale: np.ndarray,
                   log: Callable[[str, Any], None], thread: Any = None, *, gray: np.ndarray | None = None, at_tip: str | None = None,
                   level: float | None = None) -> np.ndarray:
        """``response`` raised inside the ``pale`` patches (`_pale_patches`) to the dark line's
        response in luma: in each patch whose median luma is below ``highlight_level`` (glare is
        the highlight rules' business) and above the thread's (``thread``, BGR in [0, 1]; None:
        not known) by 1 / ``pale_thread_ratio``, where a thread is clearly darker than the fat,
        and which in the filter's grey (``gray``, the thread's ``level`` and polarity ``at_tip``
        there, ``contrast`` at the tip) reads past the thread by ``pale_flip`` of its contrast.
        The luma filter runs in each such patch's box only (with the filter's reach)."""
        import cv2

        from .imageops import to_gray

        p = self.params
        if not pale.any():
            return response
        thread_level = None if thread is None else float(np.asarray(thread, np.float64) @ (0.114, 0.587, 0.299))
        # 16-bit labels where they cannot overflow (half the time of 32-bit ones at 1080p)
        ltype = cv2.CV_16U if int(np.count_nonzero(pale)) < 65535 else cv2.CV_32S
        count, labels, stats, _ = cv2.connectedComponentsWithStats(pale.view(np.uint8), connectivity=8, ltype=ltype)
        reach = int(np.ceil(3.0 * max(p.sigmas))) + 2  # type: ignore[attr-defined]
        height, width = pale.shape
        raised, shown = response, np.zeros_like(pale)
        for k in range(1, count):
            x, y, w, h = (int(v) for v in stats[k, :4])
            inside = labels[y : y + h, x : x + w] == k
            x0, y0, x1, y1 = max(x - reach, 0), max(y - reach, 0), min(x + w + reach, width), min(y + h + reach, height)
            near = to_gray(image[y0:y1, x0:x1]) if luma is None else np.ascontiguousarray(luma[y0:y1, x0:x1])  # the luma round the patch
            patch_luma = float(np.median(near[y - y0 : y - y0 + h, x - x0 : x - x0 + w][inside]))
            if patch_luma >= p.highlight_level or (thread_level is not None and thread_level >= p.pale_thread_ratio * patch_luma):  # type: ignore[attr-defined]
                continue
            if gray is not None and level is not None and contrast and at_tip in ("bright", "dark"):
                # in the filter's own grey the patch must read past the thread (its polarity flipped
                # there), not as its background: else the grey shows the thread on it already
                beyond = (float(np.median(gray[y : y + h, x : x + w][inside])) - level) * (1.0 if at_tip == "bright" else -1.0)
                if beyond < p.pale_flip * contrast:  # type: ignore[attr-defined]
                    continue
            under, _ = self.enhance_thread(near, "dark", contrast)  # type: ignore[attr-defined]
            under = under[y - y0 : y - y0 + h, x - x0 : x - x0 + w]
            if raised is response:
                raised = response.copy()
            window = raised[y : y + h, x : x + w]
            window[inside] = np.maximum(window[inside], under[inside])
            shown[y : y + h, x : x + w] |= inside
        if shown.any():
            log("pale", shown)
        return raised

    def _filter(self, image: np.ndarray, tip: Any, valid: np.ndarray | None, box: Any, log: Callable[[str, Any], None],
                thread: np.ndarray | None = None, colours: Any = None, grounds: list[np.ndarray] | None = None,
                plain: dict[str, Any] | None = None) -> dict[str, Any]:
        """The outputs for one view: grey conversion, polarity, response, mask and potential
        (for grey='contrast': ``thread`` the thread's colour instead of the one read at the tip,
        ``colours`` the readings at the tip when already made, `tip_colours`, ``grounds`` the
        backgrounds to show it against instead of this tip's, `both_grounds_gray`), and how much
        a black spot looks like the thread in that grey (`black_likeness`, against the least
        favourable ground). With ``pale_dark``, ``plain`` (a dict, when given) receives the mask
        before the pale patches were raised ("mask") and the patches ("pale"; given, they are
        used as they are: a second filtering of the same view)."""
        from .imageops import TipColours, auto_polarity, black_likeness, contrast_gray, local_polarity, tip_colours, tip_contrast, to_gray
        from .potential import potential_image

        p = self.params
        polarity = p.polarity  # type: ignore[attr-defined]
        level = None  # the thread's own grey level, when the colour gives it
        likeness = float("nan")
        if p.grey == "contrast":  # type: ignore[attr-defined]
            colours = colours if colours is not None or tip is None else tip_colours(image, tip)
            gray, at_tip, level = contrast_gray(image, tip, return_level=True, thread=thread, colours=colours, grounds=grounds)
            if level is not None:  # the colour gave the grey (not the luma fallback)
                used = colours.thread if thread is None else np.asarray(thread, np.float64)
                likeness = min(black_likeness(TipColours(colours.colour, used, ground))
                               for ground in (grounds if grounds is not None else [colours.background]))
        else:
            gray = to_gray(image)
            at_tip = auto_polarity(gray, tip) if polarity in ("auto", "local") else polarity
        dark = local_polarity(gray, tip, at_tip, level=level) if polarity == "local" and tip is not None else None
        contrast = tip_contrast(gray, tip, at_tip, level) if tip is not None else None
        if dark is not None:
            log("dark", dark)
            response, scale = self.enhance_local(gray, dark, contrast, box)
        else:
            response, scale = self.enhance_thread(gray, at_tip, contrast, box)
        if valid is not None:
            response = np.where(valid, response, np.float32(0.0))
        if p.highlight_bridge > 0:  # type: ignore[attr-defined]
            glare = self._glare(image, box)
            if valid is not None:
                glare &= valid
            if glare.any():
                log("highlight", glare)
                raised = np.maximum(response, np.float32(p.highlight_bridge))  # type: ignore[attr-defined]
                response = np.where(glare, raised, response)
                big = self._glare(image, box, min_area=p.highlight_dark_min_area_px) if p.highlight_dark else None  # type: ignore[attr-defined]
                if big is not None and valid is not None:
                    big &= valid
                if big is not None and big.any():
                    # every colour is darker than the clipped white: the thread there is the
                    # dark line in luma (in a colour direction its contrast can vanish)
                    ys, xs = np.nonzero(big)
                    within = (int(xs.min()), int(ys.min()), int(xs.max()) + 1, int(ys.max()) + 1)
                    under, _ = self.enhance_thread(to_gray(image) if p.grey == "contrast" else gray, "dark", contrast, within)  # type: ignore[attr-defined]
                    response = np.where(big, np.maximum(response, under), response)
        if p.pale_dark:  # type: ignore[attr-defined]
            plain = {} if plain is None else plain
            plain["mask"] = response > p.threshold  # type: ignore[attr-defined]
            if plain.get("pale") is None:
                plain["pale"] = self._pale_patches(image, valid, box, tip)
            response = self._pale_dark(image, gray if p.grey != "contrast" else None, response, contrast, plain["pale"], log,  # type: ignore[attr-defined]
                                       colours.thread if p.grey == "contrast" and colours is not None and thread is None else thread,
                                       gray=gray, at_tip=at_tip, level=level)
        mask = response > p.threshold  # type: ignore[attr-defined]
        pot = potential_image(response, form=p.potential, s=p.s, xi=p.xi, w=p.w, box=box)  # type: ignore[attr-defined]
        return {"response": response, "mask": mask, "scale": scale, "potential": pot, "black_likeness": likeness}


# ----------------------------------------------------------------------------------------- solver
class Solver(Plugin):
    """Computes the arrival-time map from the tip over the potential (eq. 11-21).

    Implement ``run``: inputs ``potential`` (P̃), ``source`` (x, y) and optionally ``mask`` (for
    early stopping); output ``time``, inf where the front never arrived.
    """

    kind = "solver"
    inputs = {
        "potential": Input(FIELD, "filter.potential", "the potential P̃; speed = 1/P̃"),
        "source": Input(POINT2, "detector.tip", "the source pixel (the tip)"),
        "mask": Input(MASK, "filter.mask", "the thread mask, for early stopping", optional=True),
    }
    outputs = {"time": Output(FIELD, "arrival time M (eq. 11), inf where not reached")}


# ----------------------------------------------------------------------------------------- tracer
class Tracer(Plugin):
    """Traces the thread from the tip to its other end on the arrival map (Section IV-C)."""

    kind = "tracer"
    inputs = {
        "time": Input(FIELD, "solver.time", "the arrival-time map"),
        "response": Input(FIELD, "filter.response", "the filter response"),
        "mask": Input(MASK, "filter.mask", "the thread mask"),
        "tip": Input(POINT2, "detector.tip", "the tip"),
        "image": Input(IMAGE, "input.image", "the rectified image (whether the thread is brighter than its background, for end_inset_bright)", optional=True),
        "black_likeness": Input(SCALAR, "filter.black_likeness", "how much a black spot looks like the thread in the filter's grey (for end_black_likeness)", optional=True),
    }
    outputs = {
        "centerline": Output(POINTS2, "the sub-pixel centreline, tip to end, rectified pixels"),
        "end": Output(POINT2, "the refined other end"),
        "turning_point": Output(POINT2, "where front propagation turned (Fig. 5)"),
        "contour": Output(POINTS2, "the raw traced pixel path, tip to end"),
    }


# ---------------------------------------------------------------------------------------- matcher
class Matcher(Plugin):
    """Pairs centreline points between the rectified views (Section IV-C, Fig. 7).

    ``run`` receives ``inputs["centerline"] = {"left": (N, 2), "right": (M, 2)}`` and returns
    ``left`` and ``right``: (K, 2) matched rectified points, tip to end, row i of one paired with
    row i of the other. ``ctx.rectification`` gives the geometry.
    """

    kind = "matcher"
    per_view = False
    inputs = {"centerline": Input(POINTS2, "tracer.centerline", "both views' centrelines")}
    outputs = {
        "left": Output(POINTS2, "matched points in the left rectified image"),
        "right": Output(POINTS2, "matched points in the right rectified image"),
    }


KIND_BASES: dict[str, type[Plugin]] = {
    "detector": Detector,
    "filter": Filter,
    "solver": Solver,
    "tracer": Tracer,
    "matcher": Matcher,
}
