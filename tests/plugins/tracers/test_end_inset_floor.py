"""end_inset_floor_px: the end inset counts the response's half-width less the filter's own blur,
so a wide thread's end lies further inside where its response falls than a thin one's."""
from __future__ import annotations

import numpy as np
import pytest
from helpers.tracing import PLUGINS, dense_polyline, grid_arrival, ridge_cost, ridge_response
from suturekit.framework.plugin import StageContext
from suturekit.plugins.tracers import locate_end

SHAPE = (60, 140)
CURVE = dense_polyline(np.array([[15.0, 30.0], [120.0, 30.0]]))


def end_of(response, **kw):
    return float(locate_end(CURVE, response, level=0.5, **kw)[-1, 0])


@pytest.mark.parametrize("width", [1.2, 2.5])
def test_the_inset_counts_the_half_width_above_the_floor(width):
    response = ridge_response(SHAPE, CURVE, width)
    fall = end_of(response, inset=0.0)
    whole = end_of(response, inset=2.0)
    rho = (fall - whole) / 2.0  # the half-width the rule measured
    assert rho > 0.5
    floored = end_of(response, inset=2.0, inset_floor=0.5)
    assert floored == pytest.approx(fall - 2.0 * (rho - 0.5), abs=1e-6)
    # a floor at or above the half-width: the end where the response falls, never past it
    assert end_of(response, inset=2.0, inset_floor=rho + 1.0) == pytest.approx(fall, abs=1e-6)


def test_a_wide_thread_is_set_further_in_than_a_thin_one():
    thin, wide = (ridge_response(SHAPE, CURVE, w) for w in (1.2, 2.5))
    # the floor takes the same px off both, so the wide thread's inset is the larger share of it
    def inset_px(response, floor):
        return end_of(response, inset=0.0) - end_of(response, inset=3.0, inset_floor=floor)
    assert inset_px(wide, 1.0) / inset_px(thin, 1.0) > inset_px(wide, 0.0) / inset_px(thin, 0.0) + 0.2


@pytest.mark.parametrize("name", PLUGINS)
def test_the_tracers_pass_the_floor_on(name):
    response = ridge_response(SHAPE, CURVE, 1.2)
    time = grid_arrival(ridge_cost(response), (15, 30))
    inputs = {"time": time, "response": response, "mask": response > 0.2, "tip": CURVE[0].copy()}

    def end_x(**params):
        plugin = PLUGINS[name](PLUGINS[name].Params(end_inset=2.0, **params))
        out = plugin.run(dict(inputs), StageContext(stage="trace", view="left", rng=np.random.default_rng(0)))
        return float(out["end"][0])

    assert end_x(end_inset_floor_px=0.5) - end_x() == pytest.approx(1.0, abs=0.05)
