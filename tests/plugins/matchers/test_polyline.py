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


def reference_chain(left_index, left_arc, right_arc, disparity, cost, step, slope):
    """`ordered_chain`'s dynamic programme in plain Python, one pair at a time."""
    n, reward = len(left_index), 10.0
    best, back = [0.0] * n, [-1] * n
    i = 0
    while i < n:
        group = [k for k in range(i, n) if left_index[k] == left_index[i]]
        for k in group:
            top, arg = -np.inf, -1
            for j in range(group[0]):
                allowed = step + slope * (left_arc[k] - left_arc[j])
                change = abs(disparity[k] - disparity[j])
                if right_arc[j] < right_arc[k] and change <= allowed:
                    through = best[j] - change / allowed
                    if through > top:
                        top, arg = through, j
            best[k] = (top if top > 0.0 else 0.0) + reward - cost[k]
            back[k] = arg if top > 0.0 else -1
        i = group[-1] + 1
    chain, c = [], int(np.argmax(best))
    while c >= 0:
        chain.append(c)
        c = back[c]
    return chain[::-1]


@pytest.mark.parametrize("seed", range(6))
def test_ordered_chain_equals_the_plain_dynamic_programme(seed):
    from suturekit.plugins.matchers.interpolated import ordered_chain

    rng = np.random.default_rng(seed)
    points = 120
    crossings = rng.choice([1, 1, 1, 2, 3], points)  # mostly one candidate per left point
    left_index = np.repeat(np.arange(points), crossings)
    left_arc = np.cumsum(rng.uniform(0.5, 1.5, points))[left_index]
    right_arc = left_arc + rng.normal(0, 3, len(left_index))
    disparity = 20 + np.cumsum(rng.normal(0, 0.8, len(left_index))) + np.where(rng.random(len(left_index)) < 0.1, 15, 0)
    cost = rng.uniform(0, 1, len(left_index))
    cost[::7] = cost[3]  # ties
    chain = ordered_chain(left_index, left_arc, right_arc, disparity, cost, max_disparity_step=3.0, max_disparity_slope=1.0)
    assert chain.tolist() == reference_chain(left_index, left_arc, right_arc, disparity, cost, 3.0, 1.0)
    assert 10 < len(chain) < len(left_index)
