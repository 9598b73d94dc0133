"""The thread's centreline: exact arc length, smooth, clear of itself, resting on the surface."""
from __future__ import annotations

import numpy as np
import pytest
from suturekit.framework.synth.surface import sample_heightfield
from suturekit.framework.synth.thread import (
    TRUTH_STEP_MM,
    _min_separation,
    make_thread,
    planar_curve,
    polyline_length,
)


@pytest.mark.parametrize("length", [50.0, 80.0, 100.0, 37.5])
def test_truth_polyline_has_the_requested_length(length):
    for seed in range(8):
        rng = np.random.default_rng(seed)
        field = sample_heightfield(rng, rng.uniform(0.0, 4.0), 35.0, 300.0)
        thread = make_thread(rng, field, length, rng.uniform(0.3, 0.6), 4.0)
        assert polyline_length(thread.truth_points) == pytest.approx(length, rel=1e-8)
        steps = np.linalg.norm(np.diff(thread.truth_points, axis=0), axis=1)
        np.testing.assert_allclose(steps, TRUTH_STEP_MM, rtol=0.01)


def test_thread_rests_on_the_surface_and_enters_it():
    rng = np.random.default_rng(11)
    field = sample_heightfield(rng, 3.0, 30.0, 250.0)
    thread = make_thread(rng, field, 80.0, 0.4, 4.0)
    p = thread.truth_points
    height_above = p[:, 2] - field.height(p[:, 0], p[:, 1])
    # never below the surface (up to the slope correction), at least resting on it away from the entry
    assert height_above.min() >= -1e-4
    assert np.all(height_above[:-40] >= 0.95 * thread.radius)
    # the end (where it enters the tissue) has its centre on the surface
    assert height_above[-1] == pytest.approx(0.0, abs=1e-4)
    # the dense path goes on under the surface beyond the entry
    assert thread.dense_elevation.min() < -0.5 * thread.radius


def test_planar_curve_keeps_clear_of_itself_and_is_smooth():
    for seed in range(20):
        rng = np.random.default_rng(seed)
        curve = planar_curve(rng, 100.0, clearance=4.0, min_radius=4.0)
        arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(curve, axis=0), axis=1))])
        assert arc[-1] == pytest.approx(100.0, rel=1e-3)
        assert _min_separation(curve, arc, 10.0) > 4.0
        # curvature radius at least 4 mm: turning per step below step / 4 mm
        d = np.diff(curve, axis=0)
        turn = np.abs(np.angle(np.exp(1j * np.diff(np.arctan2(d[:, 1], d[:, 0])))))
        assert turn.max() <= np.linalg.norm(d, axis=1).max() / 4.0 * 1.05
