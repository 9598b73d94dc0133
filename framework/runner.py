"""Running a validated pipeline on a stereo pair.

Stages run in topological order; per-view stages once for each view (left, then right) on the
rectified images, followed by the plugin's ``reconcile`` over both views; stereo stages once.
The two views run on two threads, and consecutive per-view stages whose plugins have nothing to
reconcile run as one stretch per view (a view never waits for the other between them: on a
pair whose left arrival map takes ten times the right one's, the right view traces meanwhile).
Every stage is timed (a per-view stage: its slower view, plus its reconcile) and every output
is type-checked and logged to Rerun by the runner. The framework's own steps — rectification
before, triangulation and length after — are timed too; ``total`` is the run's wall clock.
"""
from __future__ import annotations

import logging
import time
import zlib
from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .calibration import Calibration
from .errors import ReconstructionError, SuturekitError
from .pipeline import Pipeline
from .plugin import Plugin, StageContext
from .recording import RunRecording


@contextmanager
def _opencv_threads(count: int):
    """OpenCV's thread count set to ``count`` for the block, then restored."""
    import cv2

    previous = cv2.getNumThreads()
    cv2.setNumThreads(count)
    try:
        yield
    finally:
        cv2.setNumThreads(previous)

log = logging.getLogger(__name__)

VIEWS = ("left", "right")
RESULT_SCHEMA = "suturekit.result/1"


class StageError(SuturekitError):
    """A plugin failed in an unexpected way (a bug, not bad input): exit status 1."""

    exit_status = 1


@dataclass
class RunOutput:
    """What one run produced: the contract's result, every stage output, the timings."""

    result: dict[str, Any]
    outputs: dict[tuple[str, str | None], dict[str, Any]] = field(default_factory=dict)
    timings: dict[str, float] = field(default_factory=dict)
    rectification: Any = None
    pipeline: Pipeline | None = None

    def output(self, stage: str, view: str | None = None) -> dict[str, Any]:
        """The outputs of ``stage`` (in ``view`` for a per-view stage)."""
        return self.outputs[(stage, view)]


class Runner:
    """Instantiates each stage's plugin once; `run` may then be called for many pairs."""

    def __init__(self, pipeline: Pipeline, *, parallel: bool = True) -> None:
        self.pipeline = pipeline
        self.parallel = parallel
        self._pool: ThreadPoolExecutor | None = None
        self.plugins: dict[str, Plugin] = {}
        for name in pipeline.order:
            stage = pipeline.stages[name]
            try:
                self.plugins[name] = stage.plugin(stage.params)
            except SuturekitError:
                raise
            except Exception as exc:
                raise StageError(f"stage '{name}' ({stage.plugin.name}): could not start: {type(exc).__name__}: {exc}") from exc

    def run(
        self,
        left: np.ndarray,
        right: np.ndarray,
        calibration: Calibration,
        *,
        recording: RunRecording | None = None,
        pair_index: int = 0,
    ) -> RunOutput:
        from .stereo import Rectification

        recording = recording or RunRecording(None)
        pipeline = self.pipeline
        timings: dict[str, float] = {}
        t_start = time.perf_counter()

        t0 = time.perf_counter()
        rect = Rectification.from_calibration(calibration, alpha=pipeline.rectify.alpha)
        images = dict(zip(VIEWS, self._map(lambda v, img: rect.rectify_image(img, v), list(zip(VIEWS, (left, right))))))
        timings["rectify"] = time.perf_counter() - t0
        recording.set_pair(pair_index)
        if recording.enabled:
            recording.log_rig(rect)
            for v in VIEWS:
                recording.log_image(v, images[v])

        outputs: dict[tuple[str, str | None], dict[str, Any]] = {("input", v): {"image": images[v]} for v in VIEWS}
        failure: ReconstructionError | None = None
        points_mm, length_mm = None, None
        try:
            points_mm, length_mm = self._run_stages(outputs, images, rect, recording, timings)
        except ReconstructionError as exc:  # no thread from these tips: the detector's alternatives may give one
            failure = exc
        except SuturekitError as exc:
            # no result.json on failure (the contract), but what the detector found is kept
            if exc.detected_tips_px is None:
                exc.detected_tips_px = self._detected_tips(outputs, rect)
            raise
        offer = self._detector_offer(outputs)
        if offer.get("alternatives") and (length_mm is None or length_mm < offer["below_mm"]):
            t0 = time.perf_counter()
            retried = self._alternatives(outputs, images, rect, length_mm, offer["alternatives"])
            timings["alternatives"] = time.perf_counter() - t0
            if retried is not None:
                outputs, points_mm, length_mm = retried
                failure = None
                self._log_retry(recording, outputs, rect, points_mm)
        if failure is not None:
            if failure.detected_tips_px is None:
                failure.detected_tips_px = self._detected_tips(outputs, rect)
            raise failure
        timings["total"] = time.perf_counter() - t_start

        result = self._result(outputs, rect, points_mm, length_mm, timings)
        return RunOutput(result=result, outputs=outputs, timings=timings, rectification=rect, pipeline=pipeline)

    def _detector_offer(self, outputs: dict) -> dict[str, Any]:
        """The detector's offer of other tip pairs (its outputs ``alternatives``, (K, 2) per view,
        row k of each view one pair, and ``alternatives_below_mm``), or {} when it made none."""
        detector = self.pipeline.stage_of_kind("detector").name
        found = [outputs.get((detector, v)) or {} for v in VIEWS]
        if not all("alternatives" in f for f in found):
            return {}
        pairs = [np.asarray(f["alternatives"], np.float64).reshape(-1, 2) for f in found]
        count = min(len(p) for p in pairs)
        return {"alternatives": [tuple(p[k] for p in pairs) for k in range(count)],
                "below_mm": float(found[0].get("alternatives_below_mm", 0.0))}

    def _alternatives(self, outputs: dict, images: dict[str, np.ndarray], rect: Any, length_mm: float | None,
                      alternatives: list[tuple[np.ndarray, np.ndarray]]) -> tuple[dict, np.ndarray, float] | None:
        """For a run from the chosen tips that failed (``length_mm`` None) or gave a thread shorter
        than the detector's ``alternatives_below_mm``: every stage after the detector runs again
        from each of the detector's other tip pairs (``alternatives``, `_detector_offer`); the
        longest thread of them all is kept: (its outputs, points, length), or None where the
        chosen one stands. These runs are not recorded as they go (the winner's outputs are
        logged after, `_log_retry`)."""
        detector = self.pipeline.stage_of_kind("detector").name
        segments = self._segments()
        if [detector] not in segments:
            return None  # the detector shares its run of stages: nothing to start after it
        start = segments.index([detector]) + 1
        before = {name for segment in segments[:start] for name in segment} | {"input"}
        best: tuple[float, tuple[dict, np.ndarray, float] | None] | None = None if length_mm is None else (length_mm, None)
        for k, tips in enumerate(alternatives):
            trial = {key: value for key, value in outputs.items() if key[0] in before}
            for view, tip in zip(VIEWS, tips):
                trial[(detector, view)] = {**outputs[(detector, view)], "tip": np.asarray(tip, np.float64).copy(), "alternative": k}
            try:
                points, length = self._run_stages(trial, images, rect, RunRecording(None), {}, start=start)
            except ReconstructionError:
                continue
            if best is None or length > best[0]:
                best = (length, (trial, points, length))
        return None if best is None else best[1]

    def _log_retry(self, recording: RunRecording, outputs: dict, rect: Any, points_mm: np.ndarray) -> None:
        """Log the outputs of the stages a winning alternative ran (`_alternatives`) over the first ones."""
        if not recording.enabled:
            return
        detector = self.pipeline.stage_of_kind("detector").name
        segments = self._segments()
        for name in [name for segment in segments[segments.index([detector]):] for name in segment]:
            self._log_outputs(recording, name, outputs)
        matched = outputs[(self.pipeline.stage_of_kind("matcher").name, None)]
        recording.log_world(points_mm, _keypoints_3d(matched, rect))
        import rerun as rr

        k = outputs[(detector, "left")].get("alternative")
        tips = ", ".join(f"{v} {np.round(np.asarray(outputs[(detector, v)]['tip'], np.float64), 1).tolist()}" for v in VIEWS)
        recording.log(f"{detector}/alternative", rr.TextLog(f"traced again from the detector's alternative pair {k} ({tips}, rectified px): the longest thread"))

    def _run_stages(
        self, outputs: dict, images: dict[str, np.ndarray], rect: Any, recording: RunRecording, timings: dict[str, float],
        start: int = 0,
    ) -> tuple[np.ndarray, float]:
        """Every stage in order (from the ``start``-th run of stages, `_segments`: those before
        it already in ``outputs``), then the triangulation; ``outputs`` and ``timings`` filled as
        they go (so a failure leaves what came before it)."""
        from .reconstruct import reconstruct

        pipeline = self.pipeline
        height, width = images["left"].shape[:2]
        for segment in self._segments()[start:]:
            first = pipeline.stages[segment[0]]
            if first.per_view:
                self._run_views(segment, outputs, rect, (height, width), recording, timings)
                continue
            name, stage = segment[0], first
            plugin = self.plugins[name]
            t0 = time.perf_counter()
            inputs = {}
            for k, w in stage.inputs.items():
                if w is None:
                    inputs[k] = None
                elif pipeline.stages[w.stage].per_view if w.stage in pipeline.stages else True:
                    inputs[k] = {v: outputs[(w.stage, v)][w.output] for v in VIEWS}
                else:
                    inputs[k] = outputs[(w.stage, None)][w.output]
            extras: list[tuple[str | None, str, Any]] = []
            ctx = self._context(name, None, 2, rect, (height, width), extras)
            outputs[(name, None)] = self._call(plugin, stage, inputs, ctx)
            if recording.enabled:
                for view, ename, value in extras:
                    _log_extra(recording, name, view, ename, value)
            timings[name] = time.perf_counter() - t0
            self._log_outputs(recording, name, outputs)

        matcher = pipeline.stage_of_kind("matcher")
        matched = outputs[(matcher.name, None)]
        t0 = time.perf_counter()
        points_mm, length_mm = reconstruct(matched["left"], matched["right"], rect, pipeline.reconstruct)
        points_mm = np.round(np.asarray(points_mm, np.float64), 4)  # 0.1 µm: what result.json holds
        timings["reconstruct"] = time.perf_counter() - t0
        if recording.enabled:
            keypoints = _keypoints_3d(matched, rect)
            recording.log_world(points_mm, keypoints)
        return points_mm, length_mm

    def _segments(self) -> list[list[str]]:
        """The stages in order, in runs that go through without waiting for the other view:
        consecutive per-view stages, each run ending at a stage whose plugin reconciles the two
        views (`Plugin.reconciles`) or before a stereo stage. A stereo stage is a run
        of its own."""
        segments: list[list[str]] = []
        open_run = False
        for name in self.pipeline.order:
            if not self.pipeline.stages[name].per_view:
                segments.append([name])
                open_run = False
                continue
            if open_run:
                segments[-1].append(name)
            else:
                segments.append([name])
            open_run = not self.plugins[name].reconciles
        return segments

    def _run_views(
        self, segment: list[str], outputs: dict, rect: Any, shape: tuple[int, int], recording: RunRecording,
        timings: dict[str, float],
    ) -> None:
        """A run of per-view stages: each view goes through all of them on its own thread (a view
        that finishes a stage early goes on to the next instead of waiting for the other), then
        each stage's `reconcile` over both views. A stage's time is its slower view's plus its
        reconcile. On failure the stages before the earliest failing one keep their outputs and
        that failure is raised (the left view's, when both views fail at one stage)."""
        pipeline = self.pipeline
        extras: dict[str, list[tuple[str | None, str, Any]]] = {name: [] for name in segment}

        def one_view(vi: int, view: str) -> tuple[dict[str, dict[str, Any]], dict[str, float], tuple[int, BaseException] | None]:
            done: dict[str, dict[str, Any]] = {}
            spent: dict[str, float] = {}
            for index, name in enumerate(segment):
                stage = pipeline.stages[name]
                t0 = time.perf_counter()
                try:
                    inputs = {
                        k: ((done[w.stage] if w.stage in done else outputs[(w.stage, view)])[w.output] if w else None)
                        for k, w in stage.inputs.items()
                    }
                    ctx = self._context(name, view, vi, rect, shape, extras[name])
                    done[name] = self._call(self.plugins[name], stage, inputs, ctx)
                except BaseException as exc:  # raised below, after the other view finished
                    return done, spent, (index, exc)
                spent[name] = time.perf_counter() - t0
            return done, spent, None

        per_view = dict(zip(VIEWS, self._map(one_view, list(enumerate(VIEWS)))))
        failures = [(failed[0], vi, failed[1]) for vi, view in enumerate(VIEWS) if (failed := per_view[view][2]) is not None]
        stop = min(failures, key=lambda f: f[:2])[0] if failures else len(segment)
        for name in segment[:stop]:
            t0 = time.perf_counter()
            ctx = self._context(name, None, 2, rect, shape, extras[name])
            reconciled = self.plugins[name].reconcile({view: per_view[view][0][name] for view in VIEWS}, ctx)
            if recording.enabled:  # logged here, on the thread that set the time
                for view, ename, value in extras[name]:
                    _log_extra(recording, name, view, ename, value)
            for view in VIEWS:
                outputs[(name, view)] = reconciled[view]
            timings[name] = max(per_view[view][1][name] for view in VIEWS) + time.perf_counter() - t0
            self._log_outputs(recording, name, outputs)
        if failures:
            raise min(failures, key=lambda f: f[:2])[2]

    def _log_outputs(self, recording: RunRecording, name: str, outputs: dict) -> None:
        if not recording.enabled:
            return
        stage = self.pipeline.stages[name]
        for (sname, view), values in outputs.items():
            if sname != name:
                continue
            for oname, out in stage.plugin.outputs.items():
                recording.log_output(name, view, oname, out.type, values.get(oname))

    def _detected_tips(self, outputs: dict, rect: Any) -> dict[str, list[float]] | None:
        """The detector stage's tips in original pixels (as result.json gives them); None when
        that stage has not finished."""
        detector = self.pipeline.stage_of_kind("detector").name
        if not all((detector, v) in outputs for v in VIEWS):
            return None
        return {v: _round(rect.to_original(np.asarray(outputs[(detector, v)]["tip"], np.float64)[None], v)[0]) for v in VIEWS}

    # --------------------------------------------------------------------------------- helpers
    def _map(self, fn: Any, items: list[Any]) -> list[Any]:
        """``fn(*item)`` for each item, the two views at once when ``parallel`` (OpenCV and the
        solver release the GIL); results in order, the first error raised."""
        if not self.parallel or len(items) < 2:
            return [fn(*item) for item in items]
        if self._pool is None:
            self._pool = ThreadPoolExecutor(max_workers=len(VIEWS), thread_name_prefix="suturekit-view")
        # The views already keep the cores busy: OpenCV's own worker pool, shared by both
        # threads, would only make them wait on each other (measured: slower and erratic).
        with _opencv_threads(1):
            futures = [self._pool.submit(fn, *item) for item in items]
            return [f.result() for f in futures]

    def _context(self, stage: str, view: str | None, view_index: int, rect: Any, shape: tuple[int, int], extras: list) -> StageContext:
        seed = [self.pipeline.seed, zlib.crc32(stage.encode()), view_index]

        def logger(name: str, value: Any, of_view: str | None = None) -> None:
            extras.append((of_view or view, name, np.array(value, copy=True)))

        return StageContext(
            stage=stage, view=view, rng=np.random.default_rng(seed), rectification=rect, image_shape=shape, _logger=logger
        )

    @staticmethod
    def _call(plugin: Plugin, stage: Any, inputs: dict[str, Any], ctx: StageContext) -> dict[str, Any]:
        where = f"stage '{stage.name}' ({stage.plugin.name}{', ' + ctx.view if ctx.view else ''})"
        try:
            produced = plugin.run(inputs, ctx)
        except ReconstructionError as exc:
            if not exc.stage:
                raise ReconstructionError(exc.reason, stage=stage.name, view=ctx.view or "") from exc
            raise
        except SuturekitError:
            raise
        except Exception as exc:
            log.debug("%s failed", where, exc_info=True)
            raise StageError(f"{where} failed: {type(exc).__name__}: {exc}".splitlines()[0]) from exc
        if not isinstance(produced, dict):
            raise StageError(f"{where} returned {type(produced).__name__}, not a dict of outputs")
        for oname, out in stage.plugin.outputs.items():
            if oname not in produced:
                raise StageError(f"{where} did not produce its output '{oname}'")
            problem = out.type.check(produced[oname])
            if problem:
                raise StageError(f"{where} output '{oname}' is not a {out.type}: {problem}")
        return produced

    def _result(self, outputs: dict, rect: Any, points_mm: np.ndarray, length_mm: float, timings: dict[str, float]) -> dict[str, Any]:
        pipeline = self.pipeline
        detector = pipeline.stage_of_kind("detector").name
        tracer = pipeline.stage_of_kind("tracer").name
        views = {}
        for view in VIEWS:
            tip = outputs[(detector, view)]["tip"]
            trace = outputs[(tracer, view)]
            views[view] = {
                "tip_px": _round(rect.to_original(np.asarray(tip, np.float64)[None], view)[0]),
                "end_px": _round(rect.to_original(np.asarray(trace["end"], np.float64)[None], view)[0]),
                "centerline_px": _round(rect.to_original(np.asarray(trace["centerline"], np.float64), view)),
            }
        return {
            "schema": RESULT_SCHEMA,
            "pipeline": pipeline.name,
            "stages": {n: {"plugin": s.plugin.name, "params": s.params.model_dump(mode="json")} for n, s in pipeline.stages.items()},
            "length_mm": round(float(length_mm), 4),
            "points_mm": points_mm.tolist(),
            "left": views["left"],
            "right": views["right"],
            "timings_s": {k: round(v, 5) for k, v in timings.items()},
        }


def _round(a: np.ndarray, digits: int = 3) -> list:
    return np.round(np.asarray(a, np.float64), digits).tolist()


def _keypoints_3d(matched: dict[str, np.ndarray], rect: Any) -> np.ndarray | None:
    try:
        from .reconstruct import triangulate

        left, right = np.asarray(matched["left"]), np.asarray(matched["right"])
        uvd = np.column_stack([left[:, 0], left[:, 1], left[:, 0] - right[:, 0]])
        return rect.rectified_to_left_camera(triangulate(uvd, rect))
    except Exception:  # only for display; reconstruct already validated the matches
        return None


def _log_extra(recording: RunRecording, stage: str, view: str | None, name: str, value: Any) -> None:
    from .types import ALL_TYPES

    arr = np.asarray(value)
    if arr.dtype == bool and arr.ndim == 2:
        t = ALL_TYPES["mask"]
    elif arr.ndim == 2 and arr.shape[-1] == 2 and arr.dtype.kind == "f":
        t = ALL_TYPES["points2"]
    elif arr.ndim == 2 and arr.dtype.kind == "f":
        t = ALL_TYPES["field"]
    elif arr.shape == (2,):
        t = ALL_TYPES["point2"]
        arr = arr.astype(np.float64)
    elif arr.ndim == 0 and arr.dtype.kind in "biuf":
        t, arr = ALL_TYPES["scalar"], arr.item()
    elif arr.ndim == 1 and arr.dtype.kind in "biuf":  # a few numbers (a colour, a direction): one series each
        recording.log_values(stage, view, name, arr)
        return
    elif arr.ndim == 3 and arr.shape[-1] in (1, 3, 4):
        t = ALL_TYPES["image"]
    else:
        raise TypeError(f"stage '{stage}' logged '{name}' of shape {arr.shape}, which has no display")
    recording.log_output(stage, view, name, t, arr)
