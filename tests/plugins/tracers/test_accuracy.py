"""Both tracers on rendered synthetic scenes, one of every scenario, both views, from the truth tip
(paper Tables III-IV): the far end's error, the 2D centreline error and the success rate.

The views are made the pipeline's way: rectified, the Frangi filter plugin (σ = 1-4, the grey
image along the colour direction that separates the thread at the tip, polarity from it; the
mask at 0.05; the ridge potential with w = 1e-3, under which the geodesic tracer follows the
thread better than with the default w = 0.1, whose cap makes faint clutter as quick as the
thread), MFMM stopping early on the tip's mask component as the solver plugins do.
bench/tracers.py measures the same on more scenes.

A trace succeeds when it returns and its end lies within 10 px of the truth; the error
statistics are over the successful traces. front-back is held to the issue's targets (success
95 %, end error median 2 px, 2D error mean 1 px); the classical geodesic tracer, which takes
clutter joined to the thread for its far end more often, to a lower success floor (12 of these
14 views since it weighs branch ends, 9 before).
"""
from __future__ import annotations

import numpy as np
import pytest
from helpers.tracer_scenes import prepare_view, scores
from suturekit.framework.errors import ReconstructionError
from suturekit.framework.synth import SCENARIOS, generate_scene
from suturekit.plugins.tracers import trace_front_back, trace_geodesic

SIZE = (1280, 720)
SEED = 7000
SUCCESS_END_PX = 10.0
FLOORS = {"front-back": 0.95, "geodesic": 0.75}  # success rate
END_MEDIAN_PX = {"front-back": 2.0, "geodesic": 2.5}
FILTER = {"grey": "contrast", "w": 1e-3}
TRACERS = {"front-back": trace_front_back, "geodesic": trace_geodesic}


@pytest.fixture(scope="module")
def views():
    out = []
    for i, scenario in enumerate(SCENARIOS):
        scene = generate_scene(SEED + 1000 * i, scenario, size=SIZE)
        for view in ("left", "right"):
            out.append(prepare_view(scene, view, filter_params=FILTER))
    return out


@pytest.mark.parametrize("name", TRACERS)
def test_accuracy_on_synthetic_scenes(name, views):
    ends, mean2d = [], []
    for view in views:
        try:
            trace = TRACERS[name](view.time, view.response, view.mask, view.tip, valid=view.valid)
        except ReconstructionError:
            continue
        s = scores(trace, view)
        if s["end_px"] <= SUCCESS_END_PX:
            ends.append(s["end_px"])
            mean2d.append(s["mean2d_px"])
    success = len(ends) / len(views)
    assert success >= FLOORS[name], f"{name}: success {success:.0%}"
    assert np.median(ends) <= END_MEDIAN_PX[name], f"{name}: end error median {np.median(ends):.2f} px"
    assert np.mean(mean2d) <= 1.0, f"{name}: 2D centreline mean error {np.mean(mean2d):.2f} px"
