"""Sub-pixel centreline refinement and end placement."""
from __future__ import annotations

import numpy as np
import pytest
from helpers.tracing import dense_polyline, distance_to_polyline, ridge_response
from suturekit.plugins.tracers import (
    locate_end,
    polyline_length,
    refine_centerline,
    resample_polyline,
    smooth_polyline,
)


def test_resample_keeps_ends_and_spacing():
    line = np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 5.5]])
    out = resample_polyline(line, 1.0)
    assert np.allclose(out[0], line[0]) and np.allclose(out[-1], line[-1])
    steps = np.hypot(*np.diff(out, axis=0).T)
    assert np.allclose(steps.sum(), 15.5, atol=0.8)  # the corner is cut by at most a sample
    assert np.all(np.abs(steps - 15.5 / 15) < 0.35)
    assert len(resample_polyline(line, count=7)) == 7


def test_smoothing_keeps_a_straight_line_and_its_ends():
    line = np.column_stack([np.arange(20.0), 0.5 * np.arange(20.0)])
    out = smooth_polyline(line, 3.0)
    assert np.allclose(out, line, atol=1e-9)
    zigzag = line + np.column_stack([np.zeros(20), 0.5 * (-1.0) ** np.arange(20)])
    smoothed = smooth_polyline(zigzag, 2.0)
    assert np.abs(smoothed[6:-6] - line[6:-6]).max() < 0.05  # the ends stay where they are


@pytest.mark.parametrize("centre_y", [20.0, 20.3, 20.5, 19.8])
def test_refinement_finds_a_subpixel_ridge(centre_y):
    curve = dense_polyline(np.array([[5.0, centre_y], [55.0, centre_y]]))
    response = ridge_response((40, 60), curve, sigma=1.5)
    # a staircase pixel path a pixel or two off the ridge
    xs = np.arange(8, 53)
    path = np.column_stack([xs, np.round(centre_y).astype(int) + 1 + (xs % 3 == 0)])
    out = refine_centerline(path, response)
    inner = out[3:-3]
    assert np.abs(inner[:, 1] - centre_y).max() < 0.05
    steps = np.hypot(*np.diff(out, axis=0).T)
    assert np.all(np.abs(steps - 1.0) < 0.1)


def test_refinement_follows_a_curved_ridge():
    t = np.linspace(0, np.pi, 400)
    curve = np.column_stack([40 + 25.3 * np.cos(t), 10 + 25.3 * np.sin(t)])
    response = ridge_response((50, 80), curve, sigma=1.5)
    path = np.round(np.column_stack([40 + 27 * np.cos(t), 10 + 27 * np.sin(t)])).astype(int)
    path = path[np.r_[True, np.any(np.diff(path, axis=0) != 0, axis=1)]]
    out = refine_centerline(path, response)
    d = distance_to_polyline(out[2:-2], curve)
    assert d.mean() < 0.08 and d.max() < 0.3


def test_refinement_is_not_pulled_onto_a_neighbouring_strand():
    a = dense_polyline(np.array([[5.0, 15.0], [55.0, 15.0]]))
    b = dense_polyline(np.array([[5.0, 20.0], [55.0, 20.0]]))
    response = np.maximum(ridge_response((40, 60), a, 1.2), 1.5 * ridge_response((40, 60), b, 1.2))
    path = np.column_stack([np.arange(8, 53), np.full(45, 16)])
    out = refine_centerline(path, response)
    assert np.abs(out[:, 1] - 15.0).max() < 0.1


@pytest.mark.parametrize("end_x", [40.0, 40.4, 37.7])
def test_locate_end_finds_where_the_response_falls(end_x):
    # along the axis the response is a smooth step through half height at end_x (a flat end)
    h, w = 30, 70
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float64)
    response = (np.exp(-0.5 * ((yy - 15) / 1.5) ** 2) / (1 + np.exp((xx - end_x) / 0.8))).astype(np.float32)
    for stop in (end_x - 5, end_x + 4):  # traced too short, then too long
        centerline = resample_polyline(np.array([[5.0, 15.0], [stop, 15.0]]), 1.0)
        out = locate_end(centerline, response, level=0.5, inset=0)
        assert abs(out[-1, 0] - end_x) < 0.15, (stop, out[-1])
        assert np.allclose(out[:, 1], 15.0)
        assert abs(polyline_length(out) - (end_x - 5)) < 0.15


@pytest.mark.parametrize("sigma", [1.0, 1.5, 2.5])
def test_locate_end_takes_the_round_cap_off(sigma):
    # the response falls with the distance to the centreline segment, round its end as across
    # it: its half-level contour passes ρ beyond the end, and the end goes back by ρ
    end = np.array([40.3, 15.2])
    curve = dense_polyline(np.array([[5.0, 15.2], end]))
    response = ridge_response((30, 70), curve, sigma)
    for stop in (35.0, 44.0):
        centerline = resample_polyline(np.array([[5.0, 15.0], [stop, 15.0]]), 1.0)
        out = locate_end(centerline, response)
        assert np.hypot(*(out[-1] - end)) < 0.3, (stop, out[-1])
        without = locate_end(centerline, response, inset=0)
        assert abs(without[-1, 0] - end[0] - sigma * np.sqrt(2 * np.log(2))) < 0.3


def test_locate_end_ignores_a_short_dip():
    curve = dense_polyline(np.array([[5.0, 15.0], [45.0, 15.0]]))
    response = ridge_response((30, 70), curve, 1.2)
    response[:, 37] *= 0.3  # a one-pixel highlight 8 px before the end
    centerline = resample_polyline(np.array([[5.0, 15.0], [45.0, 15.0]]), 1.0)
    out = locate_end(centerline, response)
    assert abs(out[-1, 0] - 45.0) < 0.3
