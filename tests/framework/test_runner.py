"""The runner's order of work: per-view stages without a reconcile run through per view."""
from __future__ import annotations

import threading

import numpy as np
import pytest
from helpers.scenes import HEIGHT, WIDTH, ideal_calibration
from suturekit.framework.api import prepare_pipeline
from suturekit.framework.errors import ReconstructionError
from suturekit.framework.runner import Runner


def pair() -> tuple[np.ndarray, np.ndarray]:
    images = []
    for shift in (0, -20):
        img = np.full((HEIGHT, WIDTH, 3), 180, np.uint8)
        img[119:122, 100 + shift:161 + shift] = 40
        images.append(img)
    return images[0], images[1]


@pytest.fixture
def runner(fake_plugins, fake_pipeline) -> Runner:
    return Runner(prepare_pipeline(fake_pipeline))


def test_stages_between_reconciles_form_one_stretch(runner):
    # the detector and the tracer reconcile the views; the filter and the solver do not
    assert runner._segments() == [["detect"], ["enhance", "arrival", "trace"], ["match"]]


def test_a_view_goes_on_while_the_other_is_still_at_an_earlier_stage(runner):
    right_traced = threading.Event()
    solver, tracer = runner.plugins["arrival"], runner.plugins["trace"]
    solve, trace = solver.run, tracer.run

    def slow_left_solve(inputs, ctx):
        if ctx.view == "left":  # with a barrier after each stage this would time out
            assert right_traced.wait(timeout=20), "the right view waited for the left one"
        return solve(inputs, ctx)

    def trace_and_signal(inputs, ctx):
        if ctx.view == "right":
            right_traced.set()
        return trace(inputs, ctx)

    solver.run, tracer.run = slow_left_solve, trace_and_signal
    out = runner.run(*pair(), ideal_calibration())
    assert out.result["length_mm"] == pytest.approx(180.0, rel=5e-3)
    assert {"enhance", "arrival", "trace", "total"} <= set(out.timings)


def test_the_result_is_that_of_a_barrier_after_every_stage(fake_plugins, fake_pipeline):
    stretched = Runner(prepare_pipeline(fake_pipeline))
    barriers = Runner(prepare_pipeline(fake_pipeline))
    barriers._segments = lambda: [[name] for name in barriers.pipeline.order]
    a, b = (r.run(*pair(), ideal_calibration()) for r in (stretched, barriers))
    a.result.pop("timings_s"), b.result.pop("timings_s")
    assert a.result == b.result
    for key in a.outputs:
        for name, value in a.outputs[key].items():
            assert np.array_equal(np.asarray(value), np.asarray(b.outputs[key][name]), equal_nan=True)  # NaN: none known


def test_the_earliest_failing_stage_is_reported_and_what_came_before_it_kept(runner):
    solver, filt = runner.plugins["arrival"], runner.plugins["enhance"]
    solve, enhance = solver.run, filt.run

    def fail_left(inputs, ctx):
        if ctx.view == "left":
            raise ReconstructionError("left solver gave up")
        return solve(inputs, ctx)

    def fail_right(inputs, ctx):
        if ctx.view == "right":
            raise ReconstructionError("right filter gave up")
        return enhance(inputs, ctx)

    solver.run, filt.run = fail_left, fail_right
    with pytest.raises(ReconstructionError, match="right filter") as failure:
        runner.run(*pair(), ideal_calibration())
    assert failure.value.stage == "enhance" and failure.value.view == "right"
    assert failure.value.detected_tips_px is not None  # the detector's outputs were kept


def test_a_filter_that_reconciles_the_views_ends_a_stretch(fake_plugins, fake_pipeline, monkeypatch):
    runner = Runner(prepare_pipeline(fake_pipeline))
    monkeypatch.setattr(type(runner.plugins["enhance"]), "reconciles", property(lambda self: True))
    assert runner._segments() == [["detect"], ["enhance"], ["arrival", "trace"], ["match"]]


# ------------------------------------------------------------------ the detector's other tip pairs
def _offering(runner, below_mm, alternatives=((110.0, 150.0), (90.0, 150.0))):
    """The detector offers one other pair; the tracer gives a 10 px thread from the chosen tips
    (row 120) and the usual 60 px one elsewhere; returns the list of tips traced from."""
    detector, tracer = runner.plugins["detect"], runner.plugins["trace"]
    reconcile, trace = detector.reconcile, tracer.run
    traced = []

    def offer(outputs, ctx):
        out = reconcile(outputs, ctx)
        for view, tip in zip(("left", "right"), alternatives):
            out[view] = {**out[view], "alternatives": np.array([tip]), "alternatives_below_mm": below_mm}
        return out

    def short_from_the_first_tips(inputs, ctx):
        traced.append((ctx.view, tuple(np.asarray(inputs["tip"]).round(3))))
        out = trace(inputs, ctx)
        if abs(inputs["tip"][1] - 120.0) < 1e-6:
            out = {**out, "centerline": out["centerline"][:6], "end": out["centerline"][5].copy()}
        return out

    detector.reconcile, tracer.run = offer, short_from_the_first_tips
    return traced


def test_a_short_thread_is_traced_again_from_the_detectors_other_pair_and_the_longest_kept(runner):
    traced = _offering(runner, below_mm=100.0)
    out = runner.run(*pair(), ideal_calibration())
    assert out.result["length_mm"] == pytest.approx(180.0, rel=5e-3)  # the other pair's 60 px thread
    assert np.allclose(out.outputs[("detect", "left")]["tip"], (110.0, 150.0)) and out.outputs[("detect", "left")]["alternative"] == 0
    assert len(traced) == 4 and "alternatives" in out.timings
    # what result.json reports follows: the tips are the pair traced from
    tip = out.rectification.to_rect(np.array([out.result["left"]["tip_px"]]), "left")[0]
    assert np.allclose(tip, (110.0, 150.0), atol=1e-3)


def test_a_thread_long_enough_is_kept_without_trying_others(runner):
    traced = _offering(runner, below_mm=20.0)  # the chosen pair's 10 px thread is 30 mm
    out = runner.run(*pair(), ideal_calibration())
    assert out.result["length_mm"] == pytest.approx(30.0, rel=5e-3) and len(traced) == 2
    assert "alternatives" not in out.timings and "alternative" not in out.outputs[("detect", "left")]


def test_a_failed_run_tries_the_other_pair_and_fails_as_before_when_that_fails_too(runner):
    tracer = runner.plugins["trace"]
    _offering(runner, below_mm=0.0)  # only on failure
    shortened = tracer.run

    def fail_on_row_120(inputs, ctx):
        if abs(inputs["tip"][1] - 120.0) < 1e-6:
            raise ReconstructionError("no thread here")
        return shortened(inputs, ctx)

    tracer.run = fail_on_row_120
    out = runner.run(*pair(), ideal_calibration())
    assert out.result["length_mm"] == pytest.approx(180.0, rel=5e-3)

    def fail_always(inputs, ctx):
        raise ReconstructionError("no thread anywhere" if abs(inputs["tip"][1] - 120.0) > 1e-6 else "no thread here")

    tracer.run = fail_always
    with pytest.raises(ReconstructionError, match="no thread here") as failure:  # the chosen pair's failure
        runner.run(*pair(), ideal_calibration())
    assert failure.value.detected_tips_px is not None


def test_a_recorded_run_notes_the_alternative_it_took(runner, tmp_path):
    from rerun.chunk import RrdReader
    from suturekit.framework.recording import RunRecording

    _offering(runner, below_mm=100.0)
    recording = RunRecording(tmp_path / "run.rrd", recording_id="alternatives")
    out = runner.run(*pair(), ideal_calibration(), recording=recording)
    recording.close()
    paths = {chunk.entity_path for chunk in RrdReader(tmp_path / "run.rrd").stream()}
    assert "/detect/alternative" in paths and "/left/trace/centerline" in paths
    assert out.result["length_mm"] == pytest.approx(180.0, rel=5e-3)


def test_a_recorded_run_shows_what_plugins_noted_whatever_its_shape(runner, tmp_path):
    # a filter that reconciled its colours noted a 3-vector; recorded runs crashed on it (9201 0041)
    from rerun.chunk import RrdReader
    from suturekit.framework.recording import RunRecording

    filt = runner.plugins["enhance"]
    enhance = filt.run

    def noting(inputs, ctx):
        ctx.log("colour", np.array([0.46, 0.33, 0.62], np.float32))
        ctx.log("count", 3)
        ctx.log("overlay", np.zeros((8, 8, 3), np.uint8))
        return enhance(inputs, ctx)

    filt.run = noting
    recording = RunRecording(tmp_path / "run.rrd", recording_id="notes")
    out = runner.run(*pair(), ideal_calibration(), recording=recording)
    recording.close()
    paths = {chunk.entity_path for chunk in RrdReader(tmp_path / "run.rrd").stream()}
    for view in ("left", "right"):
        assert {f"/{view}/enhance/colour", f"/{view}/enhance/count", f"/{view}/enhance/overlay"} <= paths
    assert out.result["length_mm"] == pytest.approx(180.0, rel=5e-3)

    def odd(inputs, ctx):
        ctx.log("cube", np.zeros((2, 2, 2, 2)))
        return enhance(inputs, ctx)

    filt.run = odd
    with pytest.raises(TypeError, match="stage 'enhance' logged 'cube'"):
        runner.run(*pair(), ideal_calibration(), recording=RunRecording(tmp_path / "odd.rrd", recording_id="odd"))
