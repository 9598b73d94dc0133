"""The per-view failure classes of the tip detector (bench/detector.py --failures)."""
from __future__ import annotations

import numpy as np
import pytest
from suturekit.plugins.detectors.diagnosis import FAILURE_CLASSES, classify_view

SIZE = (1280, 720)  # label boxes of 64 x 48 px
TIP = np.array([400.0, 300.0])
END = np.array([900.0, 500.0])
CLUTTER = np.array([150.0, 600.0])
THRESHOLD = 0.45


def reported(*points_and_confidences):
    return np.array([[*p, c] for p, c in points_and_confidences], np.float64).reshape(-1, 3)


def classify(proposals, found):
    return classify_view(np.asarray(proposals, np.float64).reshape(-1, 2), found, TIP, END, SIZE, THRESHOLD)


@pytest.mark.parametrize(("proposals", "found", "expected"), [
    # the tip alone, a few px off: ok
    ([TIP + 5, END], reported((TIP + (3, -2), 0.9)), "ok"),
    # the tip and a clutter point both confident: a false positive beside the true one
    ([TIP, CLUTTER], reported((TIP, 0.6), (CLUTTER, 0.5)), "clutter"),
    # the other end reported, the tip among the proposals
    ([END, TIP], reported((END, 0.8)), "other end"),
    # the other end reported but the tip never proposed: the proposer's miss comes first
    ([END, CLUTTER], reported((END, 0.8)), "not proposed"),
    # nothing proposed near the tip, nothing confident
    ([CLUTTER], reported((CLUTTER, 0.1)), "not proposed"),
    # the tip proposed and reported, but below the threshold: it does not count
    ([TIP, CLUTTER], reported((TIP, 0.3)), "below threshold"),
    # a point 30 px off the tip is not the tip (IoU < 0.5 of the 64 x 48 px boxes), nor an end
    ([TIP], reported((TIP + (30, 0), 0.9)), "clutter"),
    # the tip reported twice
    ([TIP], reported((TIP, 0.6), (TIP + (2, 1), 0.5)), "duplicate"),
])
def test_classify_view(proposals, found, expected):
    assert classify(proposals, found) == expected
    assert expected in FAILURE_CLASSES


def test_a_tip_found_by_the_stereo_step_alone_is_not_a_proposer_miss():
    # the stereo search may add the tip after the LSTM missed it: reported, so ok
    assert classify(np.zeros((0, 2)), reported((TIP, 0.7))) == "ok"
    # and with no proposals and nothing reported the proposer missed it
    assert classify(np.zeros((0, 2)), np.zeros((0, 3))) == "not proposed"
