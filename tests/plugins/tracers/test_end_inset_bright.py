"""end_inset_bright: a thread brighter than its background ends where its response does (the
dark puncture cannot prolong it), so it takes its own, smaller, end inset."""
from __future__ import annotations

import numpy as np
import pytest
from helpers.tracing import PLUGINS, dense_polyline, grid_arrival, ridge_cost, ridge_response
from suturekit.framework.plugin import StageContext

SHAPE = (60, 140)


@pytest.fixture(scope="module")
def thread():
    curve = dense_polyline(np.array([[15.0, 30.0], [120.0, 30.0]]))
    response = ridge_response(SHAPE, curve, 1.2)  # falls round the end as across: inset 1 is exact
    time = grid_arrival(ridge_cost(response), (15, 30))
    # the image the response came from: the thread bright on a dark board, or dark on a light one
    bright = (40 + 160 * response).astype(np.uint8)
    return curve, time, response, bright


def end_x(name, thread, image, likeness=None, **params):
    curve, time, response, _ = thread
    inputs = {"time": time, "response": response, "mask": response > 0.2, "tip": curve[0].copy()}
    if image is not None:
        inputs["image"] = image
    if likeness is not None:
        inputs["black_likeness"] = likeness
    plugin = PLUGINS[name](PLUGINS[name].Params(end_inset=2.75, **params))
    out = plugin.run(inputs, StageContext(stage="trace", view="left", rng=np.random.default_rng(0)))
    return float(out["end"][0])


@pytest.mark.parametrize("name", PLUGINS)
def test_a_bright_thread_takes_end_inset_bright(name, thread):
    curve, _, _, bright = thread
    truth = curve[-1, 0]
    dark = 255 - bright
    at_bright = end_x(name, thread, bright, end_inset_bright=1.0)
    at_dark = end_x(name, thread, dark, end_inset_bright=1.0)
    assert abs(at_bright - truth) < 1.0
    # the dark thread keeps end_inset (2.75 half-widths of about 1.4 px: some 2.5 px shorter)
    assert at_bright - at_dark > 1.5
    assert at_dark == pytest.approx(end_x(name, thread, None, end_inset_bright=1.0))
    assert at_dark == pytest.approx(end_x(name, thread, dark))


@pytest.mark.parametrize("name", PLUGINS)
def test_without_end_inset_bright_the_image_changes_nothing(name, thread):
    _, _, _, bright = thread
    assert end_x(name, thread, bright) == pytest.approx(end_x(name, thread, None))



def coloured(response, thread_bgr, board_bgr):
    """A colour image of the thread drawn in ``thread_bgr`` over a board of ``board_bgr``."""
    weight = np.clip(response, 0, 1)[..., None]
    return (np.asarray(board_bgr, float) * (1 - weight) + np.asarray(thread_bgr, float) * weight).astype(np.uint8)


def test_black_likeness_is_a_black_spots_contrast_along_the_threads_colour():
    from suturekit.framework.imageops import TipColours, black_likeness

    def likeness(thread, board):
        return black_likeness(TipColours(np.zeros((1, 1, 3)), np.asarray(thread, float), np.asarray(board, float)))

    assert likeness([0.2, 0.2, 0.2], [0.8, 0.8, 0.8]) == pytest.approx(0.8 / 0.6)  # black lies past a dark thread
    assert likeness([0.0, 0.0, 0.0], [0.5, 0.5, 0.5]) == pytest.approx(1.0)  # a black thread: black is the thread
    assert likeness([0.9, 0.9, 0.9], [0.5, 0.5, 0.5]) < 0  # a bright thread
    # a blue thread on a dark green board, darker in luma: its colour is hardly a darkening of it
    assert likeness([0.35, 0.1, 0.05], [0.15, 0.25, 0.12]) < 0.3


@pytest.mark.parametrize("name", PLUGINS)
def test_end_black_likeness_chooses_the_end_settings_by_the_filters_likeness(name, thread):
    _, _, _, bright = thread
    dark = 255 - bright
    at_bright = end_x(name, thread, bright, end_inset_bright=1.0)
    at_dark = end_x(name, thread, dark, end_inset_bright=1.0)
    assert at_bright - at_dark > 1.5
    # by luma the thread is a dark one; where a black spot is little like it in the filter's grey
    # (a blue thread on a dark green board) it takes the bright settings, else the dark ones
    assert end_x(name, thread, dark, 0.3, end_inset_bright=1.0) == pytest.approx(at_dark)  # no bar: luma
    assert end_x(name, thread, dark, 0.3, end_inset_bright=1.0, end_black_likeness=1.0) == pytest.approx(at_bright)
    assert end_x(name, thread, dark, 1.0, end_inset_bright=1.0, end_black_likeness=1.0) == pytest.approx(at_dark)
    assert end_x(name, thread, bright, 2.0, end_inset_bright=1.0, end_black_likeness=1.0) == pytest.approx(at_dark)
    # no likeness (the filter read no colour): the luma polarity
    for likeness in (None, float("nan")):
        assert end_x(name, thread, dark, likeness, end_inset_bright=1.0, end_black_likeness=1.0) == pytest.approx(at_dark)
        assert end_x(name, thread, bright, likeness, end_inset_bright=1.0, end_black_likeness=1.0) == pytest.approx(at_bright)


def test_the_filter_gives_the_black_likeness_of_the_grey_it_filtered(thread):
    from suturekit.framework.imageops import black_likeness, tip_colours
    from suturekit.framework.registry import default_registry

    curve, _, response, bright = thread
    frangi = default_registry().get("filter", "frangi")
    ctx = StageContext(stage="enhance", view="left", rng=np.random.default_rng(0))
    blue_on_green = coloured(response, (150, 40, 20), (40, 90, 50))  # darker than the board in luma
    out = frangi(frangi.Params(grey="contrast", polarity="auto")).run({"image": blue_on_green, "tip": curve[0].copy()}, ctx)
    assert out["black_likeness"] == pytest.approx(black_likeness(tip_colours(blue_on_green, curve[0])))
    assert out["black_likeness"] < 0.5
    dark_colour = np.dstack([255 - bright] * 3)
    out = frangi(frangi.Params(grey="contrast", polarity="auto")).run({"image": dark_colour, "tip": curve[0].copy()}, ctx)
    assert out["black_likeness"] > 1.0
    out = frangi(frangi.Params()).run({"image": blue_on_green, "tip": curve[0].copy()}, ctx)  # luma: no colour read
    assert np.isnan(out["black_likeness"])
