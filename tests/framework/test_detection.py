"""Detection metrics: box IoU, the paper's label box, precision/recall/F1 and tip errors."""
from __future__ import annotations

import numpy as np
import pytest
from suturekit.framework.detection import (
    box_iou,
    detection_scores,
    evaluate_detector,
    match_tips,
    tip_box,
)
from suturekit.framework.plugin import Detector, DetectorParams


def test_box_iou_known_values():
    a = np.array([[0, 0, 10, 10], [0, 0, 10, 10], [0, 0, 10, 10]], float)
    b = np.array([[0, 0, 10, 10], [5, 0, 15, 10], [20, 20, 30, 30]], float)
    iou = box_iou(a, b)
    assert iou.shape == (3, 3)
    assert iou[0, 0] == pytest.approx(1.0)
    assert iou[1, 1] == pytest.approx(50 / 150)  # half overlap: 50 / (100 + 100 - 50)
    assert iou[2, 2] == 0.0
    assert box_iou(np.array([0, 0, 0, 0]), np.array([0, 0, 0, 0]))[0, 0] == 0.0  # empty boxes


def test_tip_box_is_32px_at_640x480_scaled():
    box = tip_box(100.0, 50.0, (1280, 720))
    assert np.allclose(box, [100 - 32, 50 - 24, 100 + 32, 50 + 24])  # 64 x 48 at 1280x720
    assert np.allclose(tip_box(10, 10, (640, 480)), [-6, -6, 26, 26])


def test_match_tips_pairs_within_iou_only():
    truths = np.array([[100.0, 100.0], [300.0, 300.0]])
    cands = np.array([[302.0, 299.0, 0.9], [104.0, 100.0, 0.8], [200.0, 200.0, 0.7]])
    matches = sorted(match_tips(cands, truths, (640, 480)))
    assert matches == [(0, 1), (1, 0)]
    # 32 px boxes shifted by 11 px overlap with IoU (21 * 32) / (2048 - 672) < 0.5
    assert match_tips(np.array([[111.0, 100.0, 1.0]]), truths[:1], (640, 480)) == []
    assert match_tips(np.array([[110.0, 100.0, 1.0]]), truths[:1], (640, 480)) == [(0, 0)]


def test_detection_scores_counts_and_errors():
    truths = [np.array([[100.0, 100.0]]), np.array([[50.0, 60.0]]), np.array([[400.0, 200.0]])]
    predictions = [
        np.array([[101.0, 100.0, 0.9], [300.0, 300.0, 0.8]]),  # a hit and a false alarm
        np.array([[53.0, 64.0, 0.95]]),  # a hit 5 px off
        np.array([[400.0, 200.0, 0.2]]),  # a hit below the threshold: a miss
    ]
    scores = detection_scores(predictions, truths, image_sizes=(640, 480), threshold=0.5)
    assert (scores["true_positives"], scores["false_positives"], scores["false_negatives"]) == (2, 1, 1)
    assert scores["precision"] == pytest.approx(2 / 3)
    assert scores["recall"] == pytest.approx(2 / 3)
    assert scores["f1"] == pytest.approx(2 / 3)
    assert sorted(scores["tip_errors_px"]) == pytest.approx([1.0, 5.0])
    assert scores["median_tip_error_px"] == pytest.approx(3.0)
    perfect = detection_scores([t.copy() for t in [np.c_[t, [1.0]] for t in truths]], truths)
    assert perfect["f1"] == 1.0 and perfect["median_tip_error_px"] == 0.0


def test_detection_scores_rejects_mismatched_lengths():
    with pytest.raises(ValueError):
        detection_scores([np.zeros((0, 3))], [])


class _OracleDetector(Detector):
    """Candidates read from a table: the truth tip (in rectified pixels) plus an offset, and a
    weaker far-away decoy."""

    name = "oracle"
    Params = DetectorParams

    def __init__(self, tips: dict, offset: float) -> None:
        super().__init__()
        self.tips, self.offset = tips, offset

    def detect(self, image, ctx):
        x, y = self.tips[(ctx.image_shape, ctx.view)].pop(0)
        return np.array([[x + self.offset, y, 0.9], [x + 200.0, y + 150.0, 0.4]])


def test_evaluate_detector_scores_per_scenario(tmp_path):
    from helpers.fake_tips import write_fake_scenes

    scenes = write_fake_scenes(tmp_path / "scenes", 4, seed=3, size=(320, 240), scenarios=("light", "dark"))
    import json

    from suturekit.framework.calibration import load_calibration
    from suturekit.framework.stereo import Rectification

    tips: dict = {}
    for scene in scenes:
        truth = json.loads((scene / "truth.json").read_text())
        rect = Rectification.from_calibration(load_calibration(scene / "stereo.yml"))
        for view in ("left", "right"):
            xy = rect.to_rect(np.array([truth[view]["tip_px"]]), view)[0]
            tips.setdefault(((240, 320), view), []).append(tuple(xy))
    result = evaluate_detector(tmp_path / "scenes", _OracleDetector(tips, offset=2.0))
    assert set(result["scenarios"]) == {"light", "dark"}
    for summary in result["scenarios"].values():
        assert summary["images"] == 4
        assert summary["recall"] == 1.0
        assert summary["precision"] == pytest.approx(0.5)  # every decoy is a false alarm
        # 2 px at the rectified image; the ideal rig's rectification is nearly the identity
        assert summary["median_tip_error_px"] == pytest.approx(2.0, abs=0.2)
    assert len(result["rows"]) == 8
