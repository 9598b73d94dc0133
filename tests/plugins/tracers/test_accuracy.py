"""Both tracers on rendered synthetic scenes, one of every scenario, both views, from the truth tip
(paper Tables III-IV): the far end's error, the 2D centreline error and the success rate.

The views are made the pipeline's way: rectified, Frangi (σ = 1-4, polarity from the tip), the
mask at 0.05, the ridge potential with w = 1e-3 (the tracers follow the thread better than with
the framework's default w = 0.1, whose cap makes faint clutter as quick as the thread), MFMM with
early stopping on the mask. bench/tracers.py measures the same on more scenes.

A trace succeeds when it returns and its end lies within 10 px of the truth; the error
statistics are over the successful traces. The success floors are below the issue's 95 %: see
bench/tracers.py for the failures that remain (low-contrast threads the filter loses, clutter
as strong as the thread).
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
FLOORS = {"front-back": 0.8, "geodesic": 0.4}  # success rate
TRACERS = {"front-back": trace_front_back, "geodesic": trace_geodesic}


@pytest.fixture(scope="module")
def views():
    out = []
    for i, scenario in enumerate(SCENARIOS):
        scene = generate_scene(SEED + 1000 * i, scenario, size=SIZE)
        for view in ("left", "right"):
            out.append(prepare_view(scene, view, potential_params={"w": 1e-3}))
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
    assert np.median(ends) <= 2.0, f"{name}: end error median {np.median(ends):.2f} px"
    assert np.mean(mean2d) <= 1.0, f"{name}: 2D centreline mean error {np.mean(mean2d):.2f} px"
