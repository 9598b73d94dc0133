"""The adapter both tracer plugins share: one view traced by a pure trace function
(`prepare_view`, `trace_prepared`), then the two views checked against each other
(`TracerPlugin.reconcile`, `check_stereo`)."""
from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
from suturekit.framework.errors import ReconstructionError
from suturekit.framework.imageops import polarity_at_tip
from suturekit.framework.plugin import Params, StageContext, Tracer

from ._centerline import _arc_length, cut_at_arc, polyline_length, resample_polyline, rim_response, sample_bilinear, twin_spread, walk_on_rims
from ._common import Trace, TracerParams, output_sampling, reached_window, valid_region
from ._contrast_end import blend_end
from ._extent import appearance_run, thread_halfwidth
from ._silhouette import centre_on_silhouette
from ._stereo import StereoDecision, ends_on_row, other_view, shorten_past_end, stereo_retrace

VIEWS = ("left", "right")
log = logging.getLogger(__name__)


@dataclass(frozen=True)
class PreparedView:
    """One view's tracer inputs cut to the window the front reached (`reached_window`): the
    maps, the tip and the valid pixels in the window's pixels, ``offset`` (x, y) the window's
    corner in the image, ``params`` as they apply to this view, ``image`` the rectified image's
    window when wired."""

    time: np.ndarray
    response: np.ndarray
    mask: np.ndarray
    tip: np.ndarray
    valid: np.ndarray | None
    offset: np.ndarray
    params: TracerParams
    image: np.ndarray | None = None

    def trace(self, trace_fn: Callable[..., Trace], end: np.ndarray | None = None, **changes: Any) -> Trace:
        """``trace_fn`` on the window (from ``end``, image pixels, if given; with ``params``
        changed by ``changes``), its points in the image's pixels."""
        params = self.params.model_copy(update=changes) if changes else self.params
        trace = trace_fn(
            self.time, self.response, self.mask, self.tip, valid=self.valid,
            end=None if end is None else np.asarray(end, np.float64) - self.offset, **params.model_dump(),
        )
        if not self.offset.any():
            return trace
        return Trace(*(np.asarray(a, dtype=np.float64) + self.offset if np.size(a) else a
                       for a in (trace.centerline, trace.end, trace.turning_point, trace.contour, trace.front)))


def takes_dark_settings(image: np.ndarray, tip: np.ndarray, likeness: float | None, at_least: float | None) -> bool:
    """Whether a view takes the tracer's dark end settings rather than its bright ones: where the
    thread is darker than its background in luma at the tip (`polarity_at_tip`), or, with a bar
    ``at_least`` and the filter's ``likeness`` (its `black_likeness`: how much a black spot looks
    like the thread in the grey it filtered; None or NaN where it had no colour to read), where
    that is at least the bar."""
    if at_least is None or likeness is None or not np.isfinite(likeness):
        return polarity_at_tip(image, tip) == "dark"
    return float(likeness) >= at_least


def prepare_view(params: TracerParams, inputs: dict[str, Any], ctx: Any) -> PreparedView:
    """A view's inputs ready to trace: with a rectification in the context, the mask is cut to
    the valid (non-replicated) pixels; the maps are cut to the window the front reached (an
    early-stopped march leaves most of a large image unreached); with ``end_inset_bright`` (or
    ``end_contrast_inset_bright``, ``end_contrast_offset_bright_px``) and the image wired, a
    thread brighter than its background at the tip (`polarity_at_tip` on luma) takes that end
    inset (those contrast end settings); with ``end_black_likeness`` the filter's
    ``black_likeness`` chooses instead (`takes_dark_settings`)."""
    time = np.asarray(inputs["time"])
    valid = valid_region(getattr(ctx, "rectification", None), getattr(ctx, "view", None), time.shape)
    tip = np.asarray(inputs["tip"], dtype=np.float64).reshape(2)
    window = reached_window(time, tip)
    rows, cols = window
    offset = np.array([cols.start, rows.start], dtype=np.float64)
    image = inputs.get("image")
    bright_values = {"end_inset": params.end_inset_bright, "end_contrast_inset": params.end_contrast_inset_bright,
                     "end_contrast_offset_px": params.end_contrast_offset_bright_px}
    bright_values = {k: v for k, v in bright_values.items() if v is not None}
    if bright_values and image is not None and not takes_dark_settings(image, tip, inputs.get("black_likeness"), params.end_black_likeness):
        params = params.model_copy(update=bright_values)
    return PreparedView(
        time[window], np.asarray(inputs["response"])[window], np.asarray(inputs["mask"])[window], tip - offset,
        None if valid is None else valid[window], offset, params, None if image is None else np.asarray(image)[window],
    )


def check_stereo(
    prepared: dict[str, PreparedView], centerlines: dict[str, np.ndarray], trace_fn: Callable[..., Trace],
    params: TracerParams,
) -> tuple[StereoDecision, dict[str, Trace]]:
    """The two views' traces (``centerlines``, image pixels) checked against each other
    (`stereo_retrace`, with ``params``' ``stereo_row_px`` and ``stereo_past_agreement``); a view
    that went astray is traced again by ``trace_fn`` on its ``prepared`` inputs from the other
    view's end row (`ends_on_row`); with ``stereo_past_end``, after a view was lengthened the
    other may be traced shorter (`shorten_past_end`). Returns the decision and the new traces
    by view (empty: keep both)."""

    def candidates(view: str, row: float, x_range: tuple[float, float]) -> list[tuple[int, int]]:
        v = prepared[view]
        ox, oy = v.offset
        mask = v.mask if v.valid is None else v.mask & v.valid
        found = ends_on_row(v.time, v.response, mask, row - oy, (x_range[0] - ox, x_range[1] - ox))
        return [(int(x + ox), int(y + oy)) for x, y in found]

    def retrace(view: str, end: tuple[int, int], **changes: Any) -> tuple[np.ndarray, Trace] | None:
        try:
            trace = prepared[view].trace(trace_fn, np.asarray(end, np.float64), **changes)
        except ReconstructionError:
            return None
        return trace.centerline, trace

    def retrace_uncut(view: str, end: tuple[int, int]) -> tuple[np.ndarray, Trace] | None:
        return retrace(view, end, junction_turn_deg=180.0)

    def retrace_faint(view: str, end: tuple[int, int]) -> tuple[np.ndarray, Trace] | None:
        return retrace(view, end, end_level=params.stereo_end_level)  # below end_level (only wired then)

    def response_along(view: str, line: np.ndarray) -> np.ndarray:
        # along a whole line; on a thread of twin ridges read on its rims, not in the valley
        v = prepared[view]
        points = np.asarray(line, np.float64) - v.offset
        spread = twin_spread(points, v.response) if params.twin_ridges and len(points) >= 3 else 0.0
        return rim_response(points, v.response, spread) if spread > 0 else sample_bilinear(v.response, points)

    tips = {v: prepared[v].tip + prepared[v].offset for v in VIEWS}
    decision, trace = stereo_retrace(
        centerlines, tips, candidates, retrace,
        row_px=params.stereo_row_px, shorten_row_px=params.stereo_shorten_row_px,
        past_agreement=params.stereo_past_agreement, accept_px=params.stereo_accept_px,
        response_along=response_along if params.stereo_weak_extension > 0 else None,
        weak_extension=params.stereo_weak_extension, weak_own=params.stereo_weak_own,
        retrace_uncut=retrace_uncut if params.stereo_uncut_junction and params.junction_turn_deg < 180 else None,
        retrace_faint=retrace_faint if params.stereo_end_level is not None and 0 < params.stereo_end_level < params.end_level else None,
    )
    if trace is None:
        return decision, {}
    traces = {decision.view: trace}
    if params.stereo_past_end and polyline_length(trace.centerline) > polyline_length(centerlines[decision.view]):
        # the other view lengthened to this one's end row: this one may have run past the end
        other = other_view(decision.view)
        lines = {**centerlines, decision.view: trace.centerline}
        _, shorter = shorten_past_end(lines, tips, other, candidates, retrace, past_agreement=params.stereo_past_agreement,
                                      accept_px=params.stereo_accept_px)
        if shorter is not None:
            traces[other] = shorter
    return decision, traces


def appearance_cut(
    prepared: dict[str, PreparedView], centerlines: dict[str, np.ndarray], params: TracerParams
) -> dict[str, np.ndarray]:
    """Both views' centrelines (image pixels) cut where they run on past the thread's end along a
    line that no longer looks like the thread (`appearance_extent`, at ``appearance_level``), the
    end ``appearance_inset`` response half-widths before it — only when both views find such a
    stretch and their cut ends lie within ``appearance_row_px`` rows of each other (one faint
    stretch in one view is more likely the thread's than a run past its end). Returns the new
    centrelines by view (empty: keep both)."""
    if params.appearance_level <= 0 or any(prepared[v].image is None for v in VIEWS):
        return {}
    cut: dict[str, np.ndarray] = {}
    deep: dict[str, bool] = {}
    for view in VIEWS:
        v = prepared[view]
        line = resample_polyline(np.asarray(centerlines[view], np.float64) - v.offset, 1.0)
        if len(line) < 3:
            return {}
        halfwidth = thread_halfwidth(line, v.response)
        run = appearance_run(line, v.image, halfwidth=halfwidth, level=params.appearance_level,
                             two_sided=params.appearance_two_sided, reference=params.appearance_reference,
                             deep_level=params.appearance_deep_level, min_consistency=params.appearance_min_consistency,
                             step=params.appearance_step)
        if run is None:
            return {}
        last, deep[view] = run
        arc = polyline_length(line[: last + 1]) - params.appearance_inset * halfwidth
        if arc < params.min_length_px:
            return {}
        cut[view] = cut_at_arc(line, arc) + v.offset
    rows_apart = params.appearance_deep_row_px if all(deep.values()) else params.appearance_row_px
    if abs(cut["left"][-1, 1] - cut["right"][-1, 1]) > rows_apart:
        return {}
    return {view: output_sampling(line, params) for view, line in cut.items()}


def rim_walks(
    prepared: dict[str, PreparedView], centerlines: dict[str, np.ndarray], params: TracerParams
) -> dict[str, np.ndarray]:
    """Both views' centrelines (image pixels) carried on past their ends along the thread's twin
    rims (`walk_on_rims`, at most ``twin_rim_walk_px``), where both views' threads are
    twin-ridged (`twin_spread`), a view moved and the two new ends lie within
    ``appearance_row_px`` rows of each other (the one end seen in both views); farther apart, the
    walk that went on past the other's end row is cut back where it crosses it (`cut_at_row`).
    Returns the new centrelines by view (empty: keep both)."""
    if params.twin_rim_walk_px <= 0 or not params.twin_ridges:
        return {}
    walked: dict[str, np.ndarray] = {}
    moved = False
    for view in VIEWS:
        v = prepared[view]
        line = np.asarray(centerlines[view], np.float64) - v.offset
        spread = twin_spread(line, v.response)
        if spread <= 0:
            return {}
        walked[view] = walk_on_rims(line, v.response, spread, level=params.end_level, max_px=params.twin_rim_walk_px)
        # carried on: longer by a step at least (a walk may end where the trace did, its last px redrawn)
        moved = moved or polyline_length(walked[view]) > polyline_length(line) + 1.0
    if not moved:
        return {}
    def end_row(view: str) -> float:  # in image rows
        return float(walked[view][-1, 1] + prepared[view].offset[1])

    if abs(end_row("left") - end_row("right")) > params.appearance_row_px:
        # one walk went on past the other's end row (onto a shadow, a puncture): cut back to that
        # row where its walked stretch crosses it, so both end where the shorter walk found both rims
        for far, near in (("left", "right"), ("right", "left")):
            old_arc = polyline_length(np.asarray(centerlines[far], np.float64))
            cut = cut_at_row(walked[far], end_row(near) - prepared[far].offset[1], after_arc=old_arc - 8.0)
            if cut is not None:
                walked[far] = cut
                break
        else:
            return {}
        if abs(end_row("left") - end_row("right")) > params.appearance_row_px:
            return {}
    return {view: output_sampling(line, params) + prepared[view].offset for view, line in walked.items()}


def cut_at_row(line: np.ndarray, row: float, *, after_arc: float = 0.0) -> np.ndarray | None:
    """The polyline (N, 2) up to where it first crosses ``row`` beyond arc length ``after_arc``
    (its last point interpolated onto the row), or None where it does not cross it there or its
    last point lies on the near side of it."""
    line = np.asarray(line, dtype=np.float64)
    s = _arc_length(line)
    side = np.sign(line[:, 1] - row)
    start = int(np.searchsorted(s, max(after_arc, 0.0)))
    if start >= len(line) - 1 or side[start] == 0 or side[-1] == side[start]:
        return None
    k = start + int(np.argmax(side[start:] != side[start]))  # the first point on (or past) the row
    y0, y1 = line[k - 1, 1], line[k, 1]
    t = (row - y0) / (y1 - y0) if y1 != y0 else 1.0
    return np.vstack([line[:k], line[k - 1] + t * (line[k] - line[k - 1])])


def contrast_ends(
    prepared: dict[str, PreparedView], centerlines: dict[str, np.ndarray], params: TracerParams
) -> dict[str, np.ndarray]:
    """Each view's centreline (image pixels) with its end moved ``end_contrast_weight`` of the way
    to where the image's contrast along the thread ends (`blend_end`); a view whose contrast end
    cannot be read keeps its own. Returns the moved centrelines by view."""
    if params.end_contrast_weight <= 0:
        return {}
    moved: dict[str, np.ndarray] = {}
    for view in VIEWS:
        v = prepared[view]
        if v.image is None:
            continue
        line = blend_end(np.asarray(centerlines[view], np.float64) - v.offset, v.image, weight=params.end_contrast_weight,
                         max_shift_px=params.end_contrast_max_shift_px, spacing=None,
                         inset=v.params.end_contrast_inset, offset_px=v.params.end_contrast_offset_px)
        if line is None or polyline_length(line) < params.min_length_px:
            continue
        moved[view] = output_sampling(line, params) + v.offset
    return moved


def silhouette_centres(
    prepared: dict[str, PreparedView], centerlines: dict[str, np.ndarray], params: TracerParams
) -> dict[str, np.ndarray]:
    """Each view's centreline (image pixels) moved across the thread to the middle of its
    silhouette in the image (`centre_on_silhouette`); views without an image keep theirs."""
    if not params.silhouette_centre:
        return {}
    reach = params.silhouette_reach_px
    moved: dict[str, np.ndarray] = {}
    for view in VIEWS:
        v = prepared[view]
        if v.image is None or len(centerlines[view]) < 3:
            continue
        line = centre_on_silhouette(v.image, np.asarray(centerlines[view], np.float64) - v.offset,
                                    anchor_px=params.silhouette_anchor_px if params.anchor_tip else 0.0,
                                    reach_px=reach, ground_px=(reach - 4.0, reach), inner_px=reach - 6.0)
        moved[view] = line + v.offset
    return moved


def trace_outputs(trace: Trace) -> dict[str, Any]:
    """A trace as the tracer kind's outputs."""
    return {"centerline": trace.centerline, "end": trace.end, "turning_point": trace.turning_point, "contour": trace.contour}


def trace_prepared(trace_fn: Callable[..., Trace], prepared: PreparedView, ctx: Any) -> dict[str, Any]:
    """A prepared view traced, its failures turned into stage errors."""
    try:
        trace = prepared.trace(trace_fn)
    except ReconstructionError as exc:
        raise ReconstructionError(exc.reason, stage=ctx.stage, view=ctx.view or "") from None
    if len(trace.front):
        ctx.log("front", trace.front)
    return trace_outputs(trace)


class TracerPlugin(Tracer):
    """A tracer plugin over a pure trace function (``trace_function``): `run` traces one view;
    `reconcile`, with ``stereo_check``, checks the two views' ends against each other and traces
    a view that went astray again from the other's end row (`check_stereo`), cuts both views where
    they ran on past the end (`appearance_cut`) and moves each view's end towards the image's
    contrast end (`contrast_ends`); the centreline a retrace replaced is logged as that view's
    ``astray_centerline``, the one the cut replaced as ``uncut_centerline``, the end the response
    gave as ``response_end``."""

    trace_function: ClassVar[Callable[..., Trace]]

    def __init__(self, params: Params | None = None) -> None:
        super().__init__(params)
        self._prepared: dict[str, PreparedView] = {}

    def run(self, inputs: dict[str, Any], ctx: StageContext) -> dict[str, Any]:
        prepared = prepare_view(self.params, inputs, ctx)  # type: ignore[arg-type]
        outputs = trace_prepared(type(self).trace_function, prepared, ctx)
        if ctx.view in VIEWS and self.params.stereo_check:  # type: ignore[attr-defined]
            self._prepared[ctx.view] = prepared  # for `reconcile`
        return outputs

    def reconcile(self, outputs: dict[str, dict[str, Any]], ctx: StageContext) -> dict[str, dict[str, Any]]:
        prepared, self._prepared = self._prepared, {}
        p: TracerParams = self.params  # type: ignore[assignment]
        if not p.stereo_check or set(prepared) != set(VIEWS):
            return outputs
        decision, traces = check_stereo(prepared, {v: outputs[v]["centerline"] for v in VIEWS}, type(self).trace_function, p)
        if decision.view is not None:
            log.info("stage '%s': the two ends' rows differ by more than %g px; %s (rows shared %.2f -> %.2f)",
                     ctx.stage, p.stereo_row_px,
                     f"{', '.join(traces)} traced again from the other view's end row" if traces else "no new trace kept",
                     decision.agreement_before, decision.agreement_after)
        if traces:
            outputs = dict(outputs)
            for view, trace in traces.items():
                ctx.log("astray_centerline", outputs[view]["centerline"], view=view)  # what was replaced
                outputs[view] = trace_outputs(trace)
        shorter = appearance_cut(prepared, {v: outputs[v]["centerline"] for v in VIEWS}, p)
        if shorter:
            log.info("stage '%s': both views ran on past the thread's end along a line that does not look like it; "
                     "cut by %.1f and %.1f px", ctx.stage,
                     *(polyline_length(outputs[v]["centerline"]) - polyline_length(shorter[v]) for v in VIEWS))
            outputs = dict(outputs)
            for view, line in shorter.items():
                ctx.log("uncut_centerline", outputs[view]["centerline"], view=view)
                outputs[view] = {**outputs[view], "centerline": line, "end": line[-1].copy()}
        longer = rim_walks(prepared, {v: outputs[v]["centerline"] for v in VIEWS}, p)
        if longer:
            log.info("stage '%s': both views' twin rims go on past the traced ends; carried on by %.1f and %.1f px", ctx.stage,
                     *(polyline_length(longer[v]) - polyline_length(outputs[v]["centerline"]) for v in VIEWS))
            outputs = dict(outputs)
            for view, line in longer.items():
                ctx.log("unwalked_centerline", outputs[view]["centerline"], view=view)
                outputs[view] = {**outputs[view], "centerline": line, "end": line[-1].copy()}
        moved = contrast_ends(prepared, {v: outputs[v]["centerline"] for v in VIEWS}, p)
        if moved:
            log.info("stage '%s': ends moved towards the image's contrast end: %s", ctx.stage,
                     ", ".join(f"{v} {polyline_length(line) - polyline_length(outputs[v]['centerline']):+.1f} px" for v, line in moved.items()))
            outputs = dict(outputs)
            for view, line in moved.items():
                ctx.log("response_end", outputs[view]["end"], view=view)
                outputs[view] = {**outputs[view], "centerline": line, "end": line[-1].copy()}
        centred = silhouette_centres(prepared, {v: outputs[v]["centerline"] for v in VIEWS}, p)
        if centred:
            outputs = dict(outputs)
            for view, line in centred.items():
                ctx.log("ridge_centerline", outputs[view]["centerline"], view=view)
                outputs[view] = {**outputs[view], "centerline": line, "end": line[-1].copy()}
        return outputs
