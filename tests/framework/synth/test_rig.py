"""The synthetic rig: ranges after the paper, the calibration convention, and the per-pixel
inverse distortion the renderer relies on."""
from __future__ import annotations

import cv2
import numpy as np
import pytest
from suturekit.framework.synth import layout_scene
from suturekit.framework.synth.rig import UNDISTORT_CRITERIA, sample_rig


@pytest.mark.parametrize("size", [(1280, 720), (1920, 1080)])
def test_rig_ranges_at_paper_sizes(size):
    for seed in range(6):
        layout = layout_scene(seed, "tissue", size=size)
        calib = layout.rig.calibration()
        assert calib.image_size == size
        for K in (calib.K1, calib.K2):
            assert 1400 * 0.98 <= K[0, 0] <= 3000 * 1.02
            # principal point off centre, but near it
            assert K[0, 2] != pytest.approx((size[0] - 1) / 2, abs=0.5) or K[1, 2] != pytest.approx((size[1] - 1) / 2, abs=0.5)
            assert abs(K[0, 2] - size[0] / 2) < 0.06 * size[0]
        assert 40.0 <= np.linalg.norm(calib.T) <= 81.0
        assert calib.T[0, 0] < 0  # the right camera is to the right of the left one
        depth = layout.points_left()[:, 2]
        assert 140 <= depth.mean() <= 340
        assert 0.045 <= layout.mm_per_px <= 0.16
        # a toe-in and a roll: R is not the identity, so rectification matters
        angle = np.degrees(np.linalg.norm(cv2.Rodrigues(calib.R)[0]))
        assert angle > 1.0
        assert calib.D1.shape == (1, 5) and np.any(calib.D1[0, :4] != 0)


def test_right_camera_centre_and_convention():
    rig = sample_rig(np.random.default_rng(3), (1280, 720), 2000.0, 200.0)
    centre = rig.right.centre_in_left
    assert 40 <= centre[0] <= 60  # baseline along +x, at most 0.3 of the working distance
    assert abs(centre[1]) <= 1.0 and abs(centre[2]) <= 1.0
    # X_right = R X_left + T: the right camera's own centre maps to its origin
    np.testing.assert_allclose(rig.right.to_camera(centre[None])[0], 0.0, atol=1e-9)
    # the axes converge in front of the rig: a point on the left axis at the working distance
    # projects near the right image's centre
    px = rig.right.project(np.array([[0.0, 0.0, 200.0]]))[0]
    assert abs(px[0] - 640) < 0.3 * 1280


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_normalized_rays_invert_the_distortion(seed):
    layout = layout_scene(seed, "light", size=(640, 360))
    for view in layout.rig.views().values():
        rays = view.normalized_rays()
        height, width = rays.shape[:2]
        ys, xs = np.mgrid[0:height:37, 0:width:41]
        xs, ys = xs.ravel(), ys.ravel()
        ray = rays[ys, xs].astype(np.float64)
        # a point on each ray, in the left frame, projected back with the full model
        cam = np.concatenate([ray, np.ones((len(ray), 1))], axis=1) * 100.0
        points_left = (cam - view.t) @ view.R
        px = view.project(points_left)
        np.testing.assert_allclose(px, np.stack([xs, ys], axis=1), atol=0.01)
        # and OpenCV's converged undistortion agrees
        ref = cv2.undistortPoints(np.stack([xs, ys], 1).astype(np.float64).reshape(-1, 1, 2), view.K, view.D,
                                  None, None, None, UNDISTORT_CRITERIA).reshape(-1, 2)
        np.testing.assert_allclose(ray, ref, atol=0.01 / view.focal_px)
