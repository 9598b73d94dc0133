"""The pictures agree with the truth: the rendered thread's centre is where the truth points
project, the truth pixels triangulate back to the truth points, the length is exact."""
from __future__ import annotations

import cv2
import numpy as np
import pytest
from suturekit.framework.synth import generate_scene
from suturekit.framework.synth.rig import UNDISTORT_CRITERIA

PLAIN_SEEDS = [0, 1, 2, 3]


@pytest.fixture(scope="module")
def plain_scenes():
    """A black thread on a flat uniform board under even light, no sensor noise."""
    return [generate_scene(seed, "plain", size=(640, 360)) for seed in PLAIN_SEEDS]


def _dark_centroid_offsets(image: np.ndarray, centerline: np.ndarray, samples: int = 9) -> np.ndarray:
    """For truth points along the thread: where, across the thread, the rendered darkness
    (background minus intensity) has its centroid, relative to the truth point (px)."""
    grey = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY).astype(np.float32)
    background = float(np.median(grey))
    offsets = np.arange(-8.0, 8.0001, 0.05)
    out = []
    for k in np.linspace(0.1 * len(centerline), 0.9 * len(centerline), samples).astype(int):
        tangent = centerline[k + 1] - centerline[k - 1]
        tangent /= np.linalg.norm(tangent)
        normal = np.array([-tangent[1], tangent[0]])
        line = (centerline[k] + offsets[:, None] * normal).astype(np.float32)
        profile = cv2.remap(grey, line[None, :, 0], line[None, :, 1], cv2.INTER_LINEAR).ravel()
        darkness = np.clip(background - profile, 0.0, None)
        assert darkness.max() > 20  # the thread is really there
        out.append(float((darkness * offsets).sum() / darkness.sum()))
    return np.array(out)


def test_truth_projects_onto_the_rendered_centre(plain_scenes):
    worst = 0.0
    for scene in plain_scenes:
        for view, image in (("left", scene.left), ("right", scene.right)):
            centerline = np.asarray(scene.truth[view]["centerline_px"])
            offsets = _dark_centroid_offsets(image, centerline)
            worst = max(worst, float(np.abs(offsets).max()))
    assert worst <= 0.3


def test_a_shifted_truth_would_be_caught(plain_scenes):
    # the check above can fail: move the truth by half a pixel across and it sees it
    scene = plain_scenes[0]
    centerline = np.asarray(scene.truth["left"]["centerline_px"])
    tangent = np.gradient(centerline, axis=0)
    normal = np.stack([-tangent[:, 1], tangent[:, 0]], axis=1) / np.linalg.norm(tangent, axis=1, keepdims=True)
    offsets = _dark_centroid_offsets(scene.left, centerline + 0.5 * normal)
    assert np.all(np.abs(offsets + 0.5) < 0.2)


def test_truth_pixels_triangulate_to_the_truth_points(plain_scenes):
    for scene in plain_scenes:
        calib, truth = scene.calibration, scene.truth
        left = np.asarray(truth["left"]["centerline_px"], np.float64).reshape(-1, 1, 2)
        right = np.asarray(truth["right"]["centerline_px"], np.float64).reshape(-1, 1, 2)
        left_n = cv2.undistortPoints(left, calib.K1, calib.D1, None, None, None, UNDISTORT_CRITERIA).reshape(-1, 2)
        right_n = cv2.undistortPoints(right, calib.K2, calib.D2, None, None, None, UNDISTORT_CRITERIA).reshape(-1, 2)
        P1 = np.hstack([np.eye(3), np.zeros((3, 1))])
        P2 = np.hstack([calib.R, calib.T])
        X = cv2.triangulatePoints(P1, P2, left_n.T, right_n.T)
        X = (X[:3] / X[3]).T
        np.testing.assert_allclose(X, np.asarray(truth["points_mm"]), atol=0.05)


def test_points_have_the_truth_length_and_ends(plain_scenes):
    for scene in plain_scenes:
        truth = scene.truth
        points = np.asarray(truth["points_mm"])
        assert 200 <= len(points) <= 600
        length = np.linalg.norm(np.diff(points, axis=0), axis=1).sum()
        assert length == pytest.approx(truth["length_mm"], rel=1e-3)
        for view in ("left", "right"):
            line = truth[view]["centerline_px"]
            assert len(line) == len(points)
            assert truth[view]["tip_px"] == line[0] and truth[view]["end_px"] == line[-1]


def test_requested_length_is_exact():
    for length in (50.0, 63.0, 100.0):
        scene = generate_scene(5, "plain", length_mm=length, size=(320, 180))
        points = np.asarray(scene.truth["points_mm"])
        assert scene.truth["length_mm"] == length
        assert np.linalg.norm(np.diff(points, axis=0), axis=1).sum() == pytest.approx(length, rel=1e-3)
