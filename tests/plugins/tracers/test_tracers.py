"""Both tracers end to end on hand-made threads: the U whose ends lie close together, failures,
and the plugin contract."""
from __future__ import annotations

import numpy as np
import pydantic
import pytest
from helpers.tracing import (
    CAPSULE,
    PLUGINS,
    TRACE_FUNCTIONS,
    dense_polyline,
    distance_to_polyline,
    grid_arrival,
    lines_scene,
    ridge_cost,
    ridge_response,
    u_curve,
)
from suturekit.framework.errors import ReconstructionError
from suturekit.framework.plugin import StageContext, Tracer
from suturekit.framework.types import POINT2, POINTS2
from suturekit.plugins.tracers import (
    FrontBack,
    FrontBackParams,
    Geodesic,
    polyline_length,
)
from suturekit.plugins.tracers import front_back as front_back_module
from suturekit.plugins.tracers import geodesic as geodesic_module


def scene(curve: np.ndarray, shape: tuple[int, int], sigma: float = 1.2, source=None):
    response = ridge_response(shape, curve, sigma)
    src = np.round(curve[0] if source is None else source).astype(int)
    time = grid_arrival(ridge_cost(response), (int(src[0]), int(src[1])))
    return time, response, response > 0.2


@pytest.fixture(scope="module")
def u_scene():
    curve = u_curve(20.3, 29.7, 12.0, 90.0)  # the ends 9.4 px apart, the bend 78 px away
    return curve, *scene(curve, (100, 50))


@pytest.mark.parametrize("name", TRACE_FUNCTIONS)
def test_u_thread_ends_at_the_far_end_along_the_thread(name, u_scene):
    curve, time, response, mask = u_scene
    trace = TRACE_FUNCTIONS[name](time, response, mask, curve[0])
    # the end is the other leg's top, next to the tip in the image, not the bend far below
    assert np.hypot(*(trace.end - curve[-1])) < 2.0, trace.end
    assert np.allclose(trace.centerline[-1], trace.end)
    assert np.hypot(*(trace.centerline[0] - curve[0])) < 1.0
    assert abs(polyline_length(trace.centerline) - polyline_length(curve)) < 3.0
    d = distance_to_polyline(trace.centerline, curve)
    assert d.mean() < 0.3
    back = distance_to_polyline(curve[::20], trace.centerline)
    assert back.max() < 1.6  # every part of the U is covered (the far end overshoots a little)
    steps = np.hypot(*np.diff(trace.centerline, axis=0).T)
    assert np.all(np.abs(steps - 1.0) < 0.1)
    assert tuple(np.round(trace.contour[0])) == tuple(np.round(curve[0]))


def test_front_back_turning_point_is_near_the_end(u_scene):
    curve, time, response, mask = u_scene
    trace = TRACE_FUNCTIONS["front-back"](time, response, mask, curve[0])
    assert np.hypot(*(trace.turning_point - curve[-1])) < FrontBackParams().roi_size_px / 2
    assert len(trace.contour) > 0.9 * polyline_length(curve)


def test_front_back_goes_on_from_the_turning_point_when_its_region_has_no_end(u_scene, monkeypatch):
    """No pixel of the RoI passing the end's tests (a walk that turned on a faint stretch) was a
    failure; now p_turn is the first end and the other candidates are weighed against it."""
    curve, time, response, mask = u_scene
    monkeypatch.setattr(front_back_module, "end_in_roi", lambda *args, **kwargs: None)
    trace = TRACE_FUNCTIONS["front-back"](time, response, mask, curve[0])
    assert np.hypot(*(trace.end - curve[-1])) < 2.0, trace.end
    assert abs(polyline_length(trace.centerline) - polyline_length(curve)) < 3.0


def test_geodesic_turning_point_is_its_end(u_scene):
    curve, time, response, mask = u_scene
    trace = TRACE_FUNCTIONS["geodesic"](time, response, mask, curve[0])
    assert np.array_equal(trace.turning_point, trace.end)


@pytest.mark.parametrize("name", TRACE_FUNCTIONS)
def test_clutter_stuck_to_the_thread_is_not_its_end(name):
    # a thread along y = 20 and a faint, slow blob touching it near the middle: the blob's
    # pixels are reached last, but slowly, so they are not the thread's end
    curve = dense_polyline(np.array([[10.0, 20.0], [70.0, 20.0]]))
    response = ridge_response((40, 80), curve, 1.2)
    yy, xx = np.mgrid[0:40, 0:80]
    blob = np.hypot(xx - 40, yy - 27) < 5
    response = np.where(blob, np.maximum(response, 0.25), response).astype(np.float32)
    time = grid_arrival(ridge_cost(response), (10, 20))
    trace = TRACE_FUNCTIONS[name](time, response, response > 0.2, curve[0])
    assert np.hypot(*(trace.end - curve[-1])) < 2.0


@pytest.mark.parametrize("name", TRACE_FUNCTIONS)
def test_tip_on_background(name, u_scene):
    _, time, response, mask = u_scene
    with pytest.raises(ReconstructionError, match="background"):
        TRACE_FUNCTIONS[name](time, response, mask, np.array([45.0, 60.0]))


@pytest.mark.parametrize("name", TRACE_FUNCTIONS)
def test_empty_mask(name, u_scene):
    curve, time, response, mask = u_scene
    with pytest.raises(ReconstructionError, match="background"):
        TRACE_FUNCTIONS[name](time, response, np.zeros_like(mask), curve[0])


@pytest.mark.parametrize("name", TRACE_FUNCTIONS)
def test_too_short(name):
    curve = dense_polyline(np.array([[20.0, 20.0], [25.0, 20.0]]))
    time, response, mask = scene(curve, (40, 40))
    with pytest.raises(ReconstructionError, match="too short"):
        TRACE_FUNCTIONS[name](time, response, mask, curve[0])


@pytest.mark.parametrize("name", TRACE_FUNCTIONS)
def test_path_that_leaves_the_thread(name):
    # the mask is thread A, but the arrival map was computed from a source on thread B: the way
    # back from A's end runs through the background to B
    a = dense_polyline(np.array([[10.0, 12.0], [70.0, 12.0]]))
    b = dense_polyline(np.array([[10.0, 40.0], [70.0, 40.0]]))
    response = np.maximum(ridge_response((52, 80), a), ridge_response((52, 80), b))
    time = grid_arrival(ridge_cost(response), (10, 40))
    mask_a = ridge_response((52, 80), a) > 0.2
    with pytest.raises(ReconstructionError, match="leave the thread|leaves the thread"):
        TRACE_FUNCTIONS[name](time, response, mask_a, a[0])


@pytest.mark.parametrize("name", TRACE_FUNCTIONS)
def test_map_not_from_this_tip(name, u_scene):
    curve, time, response, mask = u_scene
    unreached = time.copy()
    unreached[:, :25] = np.inf
    with pytest.raises(ReconstructionError, match="not computed from the tip"):
        TRACE_FUNCTIONS[name](unreached, response, mask, curve[0])


@pytest.mark.parametrize("name", PLUGINS)
def test_plugin_contract(name, u_scene):
    curve, time, response, mask = u_scene
    plugin = PLUGINS[name](PLUGINS[name].Params(**CAPSULE))
    assert isinstance(plugin, Tracer) and plugin.name == name
    logged = {}
    ctx = StageContext(stage="trace", view="left", rng=np.random.default_rng(0), _logger=logged.__setitem__)
    out = plugin.run({"time": time, "response": response, "mask": mask, "tip": curve[0].copy()}, ctx)
    assert set(out) == set(Tracer.outputs)
    for key in ("centerline", "contour"):
        assert POINTS2.check(out[key]) is None and out[key].dtype == np.float64
    for key in ("end", "turning_point"):
        assert POINT2.check(out[key]) is None
    assert np.hypot(*(out["end"] - curve[-1])) < 2.0
    if name == "front-back":
        assert "front" in logged and POINTS2.check(logged["front"]) is None


@pytest.mark.parametrize("name", PLUGINS)
def test_plugin_failure_names_stage_and_view(name, u_scene):
    _, time, response, mask = u_scene
    ctx = StageContext(stage="trace", view="right", rng=np.random.default_rng(0))
    with pytest.raises(ReconstructionError) as info:
        PLUGINS[name]().run({"time": time, "response": response, "mask": mask, "tip": np.array([45.0, 60.0])}, ctx)
    assert info.value.stage == "trace" and info.value.view == "right"
    assert str(info.value).startswith("trace[right]: ") and "\n" not in str(info.value)


def test_registration_and_params():
    registered = []
    front_back_module.suturekit_register_plugins(registered.append)
    geodesic_module.suturekit_register_plugins(registered.append)
    assert registered == [FrontBack, Geodesic]
    with pytest.raises(pydantic.ValidationError, match="chi"):
        FrontBackParams(chi=0)
    with pytest.raises(pydantic.ValidationError, match="roi_size_px"):
        FrontBackParams(roi_size_px=1)
    with pytest.raises(pydantic.ValidationError):
        FrontBackParams(unknown=1)
    for cls in (FrontBack, Geodesic):
        for field_name, field in cls.Params.model_fields.items():
            assert field.description, f"{cls.name}.{field_name} has no description"


def test_keypoints_resample_to_the_requested_count(u_scene):
    curve, time, response, mask = u_scene
    trace = TRACE_FUNCTIONS["front-back"](time, response, mask, curve[0], keypoints=25)
    assert len(trace.centerline) == 25
    full = TRACE_FUNCTIONS["front-back"](time, response, mask, curve[0])
    assert np.allclose(trace.centerline[[0, -1]], full.centerline[[0, -1]])
    steps = np.hypot(*np.diff(trace.centerline, axis=0).T)
    spacing = polyline_length(full.centerline) / 24
    assert np.all(np.abs(steps - spacing) < 0.12 * spacing)  # chords across the bend are shorter


def test_front_back_keeps_to_the_thread_across_a_fainter_crossing_line():
    # a saturating potential (s = 10, w = 0.1) makes the faint line (0.45) about as quick as the
    # thread: eq. 22 alone follows it at the crossing; the response tie-break does not
    thread = dense_polyline(np.array([[10.0, 30.0], [110.0, 30.0]]))
    crossing = dense_polyline(np.array([[70.0, 5.0], [50.0, 55.0]]))
    shape = (60, 120)
    response = np.maximum(ridge_response(shape, thread, 1.8), 0.45 * ridge_response(shape, crossing, 1.8))
    time = grid_arrival(ridge_cost(response, s=10.0, xi=0.1, w=0.1), (10, 30))
    mask = response > 0.2
    trace = TRACE_FUNCTIONS["front-back"](time, response, mask, thread[0])
    assert np.hypot(*(trace.end - thread[-1])) < 2.0, trace.end
    assert distance_to_polyline(trace.centerline, thread).max() < 1.0
    paper_rule = TRACE_FUNCTIONS["front-back"](time, response, mask, thread[0], tie=0.0, candidates=0)
    assert np.hypot(*(paper_rule.end - thread[-1])) > 10.0


def test_front_back_stops_where_the_thread_ends_though_a_fainter_line_carries_on():
    thread = dense_polyline(np.array([[10.0, 30.0], [80.0, 30.0]]))
    crease = dense_polyline(np.array([[80.0, 30.0], [115.0, 30.0]]))
    time, response, mask = lines_scene((60, 120), [thread], [crease], faint_level=0.3)
    trace = TRACE_FUNCTIONS["front-back"](time, response, mask, thread[0])
    assert np.hypot(*(trace.end - thread[-1])) < 3.0, trace.end
    assert trace.turning_point[0] < 95


def test_front_back_takes_the_longer_of_two_lines_leaving_the_tip():
    thread = dense_polyline(np.array([[30.0, 30.0], [110.0, 30.0]]))
    stub = dense_polyline(np.array([[30.0, 30.0], [12.0, 12.0]]))  # a short line also at the tip
    time, response, mask = lines_scene((60, 120), [thread, stub])
    trace = TRACE_FUNCTIONS["front-back"](time, response, mask, thread[0])
    assert np.hypot(*(trace.end - thread[-1])) < 2.0, trace.end


@pytest.mark.parametrize("name", TRACE_FUNCTIONS)
def test_valid_region_cuts_off_a_replicated_border_streak(name):
    # the thread ends at x = 70 where the original image ends; the rectified image's replicated
    # border smears it on to x = 115
    thread = dense_polyline(np.array([[10.0, 30.0], [70.0, 30.0]]))
    streak = dense_polyline(np.array([[70.0, 30.0], [115.0, 30.0]]))
    time, response, mask = lines_scene((60, 120), [thread, streak])
    valid = np.zeros_like(mask)
    valid[:, :71] = True
    cut = TRACE_FUNCTIONS[name](time, response, mask, thread[0], valid=valid)
    assert cut.end[0] < 71.5
    whole = TRACE_FUNCTIONS[name](time, response, mask, thread[0])
    assert whole.end[0] > 110


@pytest.mark.parametrize("name", TRACE_FUNCTIONS)
def test_plugin_runs_on_the_reached_window(name, u_scene):
    """The plugin traces on the window the front reached and shifts the points back: the same
    thread as the pure function on the whole image, placed far from the image's origin."""
    from suturekit.plugins.tracers._common import reached_window

    curve, time, response, _ = u_scene
    big_time = np.full((300, 260), np.inf)
    big_time[150:250, 170:220] = time
    big_response = np.zeros((300, 260), np.float32)
    big_response[150:250, 170:220] = response
    big_mask = big_response > 0.2
    tip = curve[0] + [170.0, 150.0]
    rows, cols = reached_window(big_time, tip, margin=10)
    assert (rows.start, rows.stop, cols.start, cols.stop) == (140, 260, 160, 230)
    whole = TRACE_FUNCTIONS[name](big_time, big_response, big_mask, tip)
    ctx = StageContext(stage="trace", view="left", rng=np.random.default_rng(0))
    plugin = PLUGINS[name](PLUGINS[name].Params(**CAPSULE))
    out = plugin.run({"time": big_time, "response": big_response, "mask": big_mask, "tip": tip}, ctx)
    assert out["centerline"].shape == whole.centerline.shape
    assert np.abs(out["centerline"] - whole.centerline).max() < 1e-3
    assert np.abs(out["end"] - whole.end).max() < 1e-3
