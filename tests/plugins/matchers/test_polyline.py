"""`near_polyline`: the same decision as scoring's point-to-polyline distance within a radius."""
from __future__ import annotations

import numpy as np
import pytest
from suturekit.framework.scoring import point_to_polyline_distances
from suturekit.plugins.matchers.polyline import near_polyline


def wiggly_polyline(n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    s = np.linspace(0, 6, n)
    return np.column_stack([300 + 200 * np.cos(s) + rng.normal(0, 0.3, n), 400 + 150 * np.sin(2 * s) + rng.normal(0, 0.3, n)])


@pytest.mark.parametrize("radius", [0.5, 3.0, 10.0])
@pytest.mark.parametrize("n", [1, 2, 400])
def test_agrees_with_the_distances_of_scoring(radius, n):
    line = wiggly_polyline(n, seed=n)
    rng = np.random.default_rng(7)
    # points on, near and far from the line, and some exactly at the radius from a vertex
    on = line[rng.integers(0, n, 300)] + rng.normal(0, 2 * radius, (300, 2))
    far = rng.uniform(0, 800, (200, 2))
    at = line[rng.integers(0, n, 50)] + np.array([radius, 0.0])
    points = np.vstack([on, far, at, [[np.nan, 5.0]]])
    expected = point_to_polyline_distances(points, line) <= radius
    got = near_polyline(points, line, radius)
    assert got.dtype == bool and np.array_equal(got, expected)
    assert expected.any() and not expected.all()


def test_an_empty_polyline_is_an_error():
    with pytest.raises(ValueError, match="no points"):
        near_polyline(np.zeros((3, 2)), np.zeros((0, 2)), 1.0)
