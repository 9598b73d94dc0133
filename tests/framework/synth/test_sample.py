"""The bundled sample pair (data/sample) is a complete, consistent scene."""
from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import suturekit.data
from suturekit.framework.calibration import load_calibration
from suturekit.framework.synth import TRUTH_SCHEMA
from suturekit.framework.synth.rig import UNDISTORT_CRITERIA

SAMPLE = Path(suturekit.data.__file__).parent / "sample"


def test_sample_files_are_small_and_complete():
    names = {p.name for p in SAMPLE.iterdir()}
    assert {"left.png", "right.png", "stereo.yml", "truth.json", "README.md", "LICENSE"} <= names
    assert sum(p.stat().st_size for p in SAMPLE.iterdir()) < 3_000_000
    assert "suturekit synth" in (SAMPLE / "README.md").read_text() and "CC0" in (SAMPLE / "LICENSE").read_text()


def test_sample_truth_matches_its_pictures_and_calibration():
    truth = json.loads((SAMPLE / "truth.json").read_text())
    calib = load_calibration(SAMPLE / "stereo.yml")
    assert truth["schema"] == TRUTH_SCHEMA and truth["scenario"] in ("tissue", "porcine")
    assert abs(truth["length_mm"] - 80.0) < 10.0
    assert calib.image_size == (1280, 720)
    points = np.asarray(truth["points_mm"])
    P1 = np.hstack([np.eye(3), np.zeros((3, 1))])
    P2 = np.hstack([calib.R, calib.T])
    views = []
    for view, K, D in (("left", calib.K1, calib.D1), ("right", calib.K2, calib.D2)):
        image = cv2.imread(str(SAMPLE / f"{view}.png"))
        assert image.shape == (720, 1280, 3)
        px = np.asarray(truth[view]["centerline_px"])
        grey = image.mean(axis=2)
        on = grey[np.rint(px[:, 1]).astype(int), np.rint(px[:, 0]).astype(int)]
        assert np.median(on) < np.median(grey) - 30  # the thread is where the truth says
        views.append(cv2.undistortPoints(px.reshape(-1, 1, 2), K, D, None, None, None, UNDISTORT_CRITERIA).reshape(-1, 2))
    X = cv2.triangulatePoints(P1, P2, views[0].T, views[1].T)
    np.testing.assert_allclose((X[:3] / X[3]).T, points, atol=0.05)
