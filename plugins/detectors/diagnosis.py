"""Why a view's tip detection failed: one class per view from its LSTM proposals, its reported
candidates and the truth (the development-set analysis of ``MODEL_CARD.md``, run by
``bench/detector.py --failures``).

A view fails when the candidates it reports at or above the detector's threshold are not
exactly the tip (the scoring of Table II: IoU >= 0.5 of the 32 px label boxes at 640x480,
`suturekit.framework.detection`). The classes, first match wins:

- ``ok``: the tip is reported and nothing else;
- ``not proposed``: the tip is neither reported nor among the LSTM's proposals to the refiner
  (the proposer's miss: no choice after it can find the tip);
- ``other end``: a reported candidate is the thread's other end (where it enters the tissue);
- ``clutter``: a reported candidate is neither end (a distractor, a crease, a wrong point);
- ``below threshold``: the tip was proposed, nothing reached the threshold;
- ``duplicate``: the tip reported twice (one of the two is a false positive).
"""
from __future__ import annotations

import numpy as np
from suturekit.framework.detection import match_tips

FAILURE_CLASSES = ("ok", "not proposed", "other end", "clutter", "below threshold", "duplicate")


def classify_view(proposals: np.ndarray, reported: np.ndarray, tip: np.ndarray, other_end: np.ndarray,
                  image_size: tuple[int, int], threshold: float, iou: float = 0.5) -> str:
    """The class (one of `FAILURE_CLASSES`) of one view. ``proposals`` (N, 2+) the LSTM's
    candidates given to the refiner, ``reported`` (M, 3) the detector's final (x, y, confidence),
    ``tip`` and ``other_end`` (2,) the truth, all in the pixels of an image of ``image_size``
    (width, height)."""
    reported = np.asarray(reported, np.float64).reshape(-1, 3)
    confident = reported[reported[:, 2] >= threshold]
    tip = np.asarray(tip, np.float64).reshape(1, 2)
    other_end = np.asarray(other_end, np.float64).reshape(1, 2)

    def is_at(points: np.ndarray, target: np.ndarray) -> np.ndarray:
        hits = np.zeros(len(points), bool)
        for i in range(len(points)):
            hits[i] = bool(match_tips(points[i : i + 1, :2], target, image_size, iou))
        return hits

    at_tip = is_at(confident, tip)
    if at_tip.sum() == 1 and len(confident) == 1:
        return "ok"
    proposals = np.asarray(proposals, np.float64)
    proposals = proposals.reshape(-1, proposals.shape[-1] if proposals.size else 2)
    if not at_tip.any() and not is_at(proposals, tip).any():
        return "not proposed"
    wrong = confident[~at_tip]
    if len(wrong) and is_at(wrong, other_end).any():
        return "other end"
    if len(wrong):
        return "clutter"
    return "duplicate" if at_tip.any() else "below threshold"
