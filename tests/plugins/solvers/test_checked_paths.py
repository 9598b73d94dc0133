"""The solver plugins' shortcuts give what the full checks give: `march_speed` over a speed
whose extremes are known (`check_speed_extremes`) is `arrival_time`, and `source_component`
on the mask's bounding box is the component found over the whole image."""
from __future__ import annotations

import cv2
import numpy as np
import pytest
from suturekit.plugins.solvers.early_stop import _nearest_on, source_component
from suturekit.plugins.solvers.fast_marching import arrival_time, check_speed_extremes, march_speed


def whole_image_component(mask, source, dilation_px, snap_radius_px):
    """`source_component` as it ran over the whole image."""
    region = np.ascontiguousarray(np.asarray(mask) != 0, dtype=np.uint8)
    if dilation_px > 0:
        disc = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * dilation_px + 1, 2 * dilation_px + 1))
        region = cv2.dilate(region, disc)
    seed = _nearest_on(region, source, snap_radius_px)
    if seed is None:
        return None
    filled = np.zeros((region.shape[0] + 2, region.shape[1] + 2), np.uint8)
    cv2.floodFill(region, filled, seed, 1, 0, 0, 8 | cv2.FLOODFILL_MASK_ONLY | (1 << 8))
    return filled[1:-1, 1:-1].astype(bool)


@pytest.mark.parametrize("seed", range(30))
def test_source_component_on_the_box_is_the_whole_image_one(seed):
    rng = np.random.default_rng(seed)
    h, w = int(rng.integers(20, 70)), int(rng.integers(20, 70))
    mask = rng.random((h, w)) < rng.choice([0.0, 0.003, 0.02, 0.1])
    if seed % 3 == 0:  # a blob touching the image edge
        mask[: int(rng.integers(1, h)), : int(rng.integers(1, 6))] = True
    source = rng.uniform(-0.4, [w - 0.6, h - 0.6])
    for dilation, snap in ((3, 10.0), (0, 4.0), (1, 0.0), (6, 40.0)):
        expected = whole_image_component(mask, source, dilation, snap)
        got = source_component(mask, source, dilation_px=dilation, snap_radius_px=snap)
        if expected is None:
            assert got is None
        else:
            assert got.dtype == bool and got.shape == mask.shape and got.any()
            np.testing.assert_array_equal(got, expected)


def test_march_speed_with_known_extremes_is_arrival_time():
    rng = np.random.default_rng(4)
    potential = rng.uniform(0.01, 50.0, (40, 60))
    speed = np.divide(1.0, potential)
    # 1 / the potential's extremes are the speed's, exactly (the division rounds monotonically)
    assert 1.0 / potential.max() == speed.min() and 1.0 / potential.min() == speed.max()
    checked = check_speed_extremes(speed, 1.0 / potential.max(), 1.0 / potential.min())
    stop = np.zeros(speed.shape, bool)
    stop[10:20, 20:40] = True
    for kwargs in ({}, {"scheme": "fmm", "order": 1}, {"stop_mask": stop}, {"max_time": 5.0}):
        np.testing.assert_array_equal(march_speed(checked, (13.2, 21.7), **kwargs), arrival_time(speed, (13.2, 21.7), **kwargs))


@pytest.mark.parametrize(("low", "high", "message"), [(0.0, 1.0, "> 0"), (0.5, np.inf, "inf"), (1e-120, 1.0, "within")])
def test_check_speed_extremes_rejects_what_arrival_time_rejects(low, high, message):
    speed = np.ones((5, 5))
    speed[2, 3] = low if low < 0.5 else high
    with pytest.raises(ValueError, match=message):
        check_speed_extremes(speed, min(low, 1.0), max(high, 1.0))
    with pytest.raises(ValueError, match=message):
        arrival_time(speed, (0, 0))
