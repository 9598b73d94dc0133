"""The end read from the image's contrast (`contrast_end`, `blend_end`) and the tracers'
``end_contrast_weight``: a thread whose traced end lies short of or past where the thread stops in
the image is moved towards that place, in both views."""
from __future__ import annotations

import numpy as np
import pytest
from helpers.tracing import PLUGINS, dense_polyline, grid_arrival, ridge_cost, ridge_response, trace_both_views
from suturekit.plugins.tracers._centerline import polyline_length
from suturekit.plugins.tracers._contrast_end import blend_end, contrast_end, move_end

BACKGROUND = np.array([150.0, 110.0, 100.0])
THREAD = np.array([40.0, 60.0, 90.0])


def line(a, b, step=1.0):
    return dense_polyline(np.array([a, b], dtype=np.float64), step=step)


def thread_image(shape, start, end, sigma=1.2, noise=0.0, seed=0, colour=THREAD):
    """An RGB image of a straight thread (Gaussian across, ``sigma``) from ``start`` to ``end``,
    its end cut square and blurred along as across."""
    core = np.zeros(shape)
    curve = line(start, end, 0.1)
    core[np.clip(np.round(curve[:, 1]).astype(int), 0, shape[0] - 1), np.clip(np.round(curve[:, 0]).astype(int), 0, shape[1] - 1)] = 1.0
    import cv2

    weight = cv2.GaussianBlur(core.astype(np.float32), (0, 0), sigma)
    weight /= weight.max()
    image = BACKGROUND + weight[..., None] * (np.asarray(colour, np.float64) - BACKGROUND)
    if noise:
        image = image + np.random.default_rng(seed).normal(0, noise, image.shape)
    return np.clip(image, 0, 255).astype(np.uint8)


@pytest.mark.parametrize("traced_to", [125.0, 140.0, 150.0])
def test_the_fall_of_the_contrast_is_where_the_thread_stops(traced_to):
    image = thread_image((80, 200), (20.0, 40.0), (140.0, 40.0), noise=3.0)
    centreline = line([20.0, 40.0], [traced_to, 40.0])
    fall = contrast_end(centreline, image, inset=0.0, offset_px=0.0)
    assert fall is not None and abs(fall - 120.0) < 1.5, fall  # the thread's end, 120 px from the start
    # the end lies the thread's half-width (about 2 px here) and offset_px back
    inset = contrast_end(centreline, image, inset=1.0, offset_px=0.5)
    assert 1.5 < fall - inset < 4.0, (fall, inset)


def test_a_diagonal_thread_and_a_grey_image():
    image = thread_image((160, 200), (20.0, 20.0), (120.0, 120.0), noise=2.0)
    centreline = line([20.0, 20.0], [110.0, 110.0])  # 14 px short of the end
    fall = contrast_end(centreline, image.mean(axis=2), inset=0.0, offset_px=0.0)
    assert fall is not None and abs(fall - 100 * np.sqrt(2)) < 1.5, fall


def test_no_contrast_end_where_it_cannot_be_read():
    image = thread_image((80, 200), (20.0, 40.0), (180.0, 40.0))
    assert contrast_end(line([20.0, 40.0], [50.0, 40.0]), image) is None  # shorter than the reference
    assert contrast_end(line([20.0, 40.0], [120.0, 40.0]), image) is None  # no fall near the end
    plain = np.full((80, 200, 3), 120, np.uint8)
    assert contrast_end(line([20.0, 40.0], [120.0, 40.0]), plain) is None  # nothing to tell apart


def test_move_end_cuts_or_extends_straight_on():
    centreline = line([0.0, 0.0], [30.0, 0.0])
    assert np.allclose(move_end(centreline, 12.5)[-1], [12.5, 0.0])
    longer = move_end(centreline, 36.0)
    assert np.allclose(longer[-1], [36.0, 0.0]) and np.array_equal(longer[:-1], centreline)


def test_blend_end_moves_part_of_the_way_and_refuses_a_far_end():
    image = thread_image((80, 200), (20.0, 40.0), (140.0, 40.0), noise=3.0)
    centreline = line([20.0, 40.0], [130.0, 40.0])
    target = contrast_end(centreline, image)
    half = blend_end(centreline, image, weight=0.5)
    assert half is not None
    assert abs(polyline_length(half) - (110.0 + 0.5 * (target - 110.0))) < 1.0
    steps = np.diff(half, axis=0)
    assert np.allclose(steps[:, 1], 0.0) and np.allclose(steps[:, 0], steps[0, 0]) and abs(steps[0, 0] - 1.0) < 0.05  # resampled evenly at about the spacing
    assert blend_end(centreline, image, weight=0.5, max_shift_px=0.5 * abs(target - 110.0)) is None


def _views(traced_past=12.0, disparity=30.0, colour=THREAD):
    """Both views of a straight thread that ends at x = 120 (left view), whose response (it
    saturates) carries on ``traced_past`` px beyond, as a faint crease would."""
    inputs = {}
    for view, shift in (("left", 0.0), ("right", disparity)):
        start, end = np.array([30.0, 40.0]) - [shift, 0.0], np.array([120.0, 40.0]) - [shift, 0.0]
        response = ridge_response((80, 200), line(list(start), list(end + [traced_past, 0.0]), 0.1), 1.2)
        tip = start.copy()
        time = grid_arrival(ridge_cost(response), (int(tip[0]), int(tip[1])))
        image = thread_image((80, 200), start, end, noise=2.0, seed=1 if view == "left" else 2, colour=colour)
        inputs[view] = {"time": time, "response": response, "mask": response > 0.2, "tip": tip, "image": image}
    return inputs


@pytest.mark.parametrize("name", PLUGINS)
def test_the_tracers_move_both_ends_towards_the_image_end(name):
    inputs = _views()
    before, after, logged = trace_both_views(name, inputs, end_contrast_weight=1.0, end_contrast_inset=0.0, end_contrast_offset_px=0.0)
    for view, shift in (("left", 0.0), ("right", 30.0)):
        assert before[view]["end"][0] + shift > 127.0, before[view]["end"]  # the response carried the trace on
        end = after[view]["end"]
        assert abs(end[0] + shift - 120.0) < 2.0, (view, end)
        assert np.array_equal(after[view]["centerline"][-1], end)
    assert sorted(view for entry, _, view in logged if entry == "response_end") == ["left", "right"]
    # half of the way with weight 0.5; off by default
    _, half, _ = trace_both_views(name, inputs, end_contrast_weight=0.5, end_contrast_inset=0.0, end_contrast_offset_px=0.0)
    for view, shift in (("left", 0.0), ("right", 30.0)):
        midway = 0.5 * (before[view]["end"][0] + shift + 120.0)
        assert abs(half[view]["end"][0] + shift - midway) < 1.5, (view, half[view]["end"])
    _, kept, _ = trace_both_views(name, inputs)
    assert all(np.array_equal(kept[v]["centerline"], before[v]["centerline"]) for v in ("left", "right"))


@pytest.mark.parametrize("name", PLUGINS)
def test_a_bright_thread_takes_the_bright_inset(name):
    """A thread brighter than its background (luma, at the tip) is placed by
    end_contrast_inset_bright and end_contrast_offset_bright_px, a dark one by the others."""
    settings = dict(end_contrast_weight=1.0, end_contrast_inset=0.0, end_contrast_offset_px=6.0,
                    end_contrast_inset_bright=0.0, end_contrast_offset_bright_px=0.0)
    for colour, end_x in (((230.0, 220.0, 210.0), 120.0), (THREAD, 114.0)):
        _, after, _ = trace_both_views(name, _views(colour=colour), **settings)
        for view, shift in (("left", 0.0), ("right", 30.0)):
            assert abs(after[view]["end"][0] + shift - end_x) < 2.0, (colour, view, after[view]["end"])
