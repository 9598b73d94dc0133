"""The band of pixels around a projected polyline finds every pixel within reach, with the exact
distance to the nearest segment and the side it lies on."""
from __future__ import annotations

import numpy as np
from suturekit.framework.scoring import point_to_polyline_distances
from suturekit.framework.synth.raster import decimate, polyline_band


def _spiral(n=400):
    s = np.linspace(0.0, 1.0, n)
    angle = 5.0 * s + 0.3
    radius = 30 + 50 * s
    return np.stack([100 + radius * np.cos(angle), 90 + radius * np.sin(angle)], axis=1)


def test_band_matches_brute_force():
    width, height = 220, 190
    line = _spiral()
    # a mild barrel-like warp between "distorted" and "ideal" pixels
    ys, xs = np.mgrid[0:height, 0:width].astype(np.float32)
    ideal_map = np.dstack([xs + 0.0004 * (xs - 110) * (ys - 95), ys - 0.0003 * (xs - 110) ** 2]).astype(np.float32)
    ideal_line = np.stack([line[:, 0] + 0.0004 * (line[:, 0] - 110) * (line[:, 1] - 95),
                           line[:, 1] - 0.0003 * (line[:, 0] - 110) ** 2], axis=1)
    reach = np.linspace(3.0, 7.0, len(line))
    keep = decimate(line, 2.0)
    band = polyline_band(line[keep], ideal_line[keep], reach[keep], ideal_map)
    # brute force over every pixel, with the polyline as rendered (the kept vertices)
    q = ideal_map.reshape(-1, 2).astype(np.float64)
    dist = point_to_polyline_distances(q, ideal_line[keep])
    inner = np.flatnonzero(dist <= reach.min())
    assert set(inner) <= set(band.index.tolist())
    # within the smallest reach every pixel has its exact distance (near the band's edge a pixel
    # may be out of its nearest segment's own reach and keep the next one's)
    where = {int(i): k for k, i in enumerate(band.index)}
    found = np.array([abs(band.signed_distance[where[int(i)]]) for i in inner])
    np.testing.assert_allclose(found, dist[inner], atol=1e-3)
    assert np.all(np.abs(band.signed_distance) <= reach.max() + 1e-4)
    assert len(np.unique(band.index)) == len(band.index)


def test_band_sign_is_the_side_of_travel():
    # a horizontal line travelling +x: (-dy, dx) = (0, 1) points down the image (+y)
    line = np.stack([np.linspace(10, 90, 41), np.full(41, 50.0)], axis=1)
    ys, xs = np.mgrid[0:100, 0:100].astype(np.float32)
    band = polyline_band(line, line, np.full(41, 4.0), np.dstack([xs, ys]))
    rows = band.index // 100
    assert np.all(np.sign(band.signed_distance[rows > 50]) == 1)
    assert np.all(np.sign(band.signed_distance[rows < 50]) == -1)


def test_decimate_keeps_ends_and_spacing():
    line = _spiral(2000)
    keep = decimate(line, 2.0)
    assert keep[0] == 0 and keep[-1] == len(line) - 1
    step = np.linalg.norm(np.diff(line[keep], axis=0), axis=1)
    assert step.max() <= 2.0 + np.linalg.norm(np.diff(line, axis=0), axis=1).max()
