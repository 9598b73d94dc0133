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


def end_x(name, thread, image, **params):
    curve, time, response, _ = thread
    inputs = {"time": time, "response": response, "mask": response > 0.2, "tip": curve[0].copy()}
    if image is not None:
        inputs["image"] = image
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
