"""A tiny exact stereo scene for framework tests: an ideal rig (no distortion, parallel cameras)."""
from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
from suturekit.framework.calibration import Calibration, save_calibration

WIDTH, HEIGHT = 320, 240


def ideal_calibration(width: int = WIDTH, height: int = HEIGHT, baseline_mm: float = 60.0) -> Calibration:
    K = np.array([[400.0, 0, width / 2], [0, 400.0, height / 2], [0, 0, 1]])
    return Calibration(
        image_size=(width, height), K1=K, D1=np.zeros((1, 5)), K2=K.copy(), D2=np.zeros((1, 5)),
        R=np.eye(3), T=np.array([[-baseline_mm], [0.0], [0.0]]),
    )


def write_pair(folder: Path, width: int = WIDTH, height: int = HEIGHT) -> dict[str, Path]:
    """left.png, right.png (a dark horizontal line on grey) and stereo.yml in ``folder``."""
    folder.mkdir(parents=True, exist_ok=True)
    paths = {"left": folder / "left.png", "right": folder / "right.png", "calib": folder / "stereo.yml"}
    for view, shift in (("left", 0), ("right", -20)):
        img = np.full((height, width, 3), 180, np.uint8)
        cv2.line(img, (100 + shift, 120), (160 + shift, 120), (40, 40, 40), 2)
        cv2.imwrite(str(paths[view]), img)
    save_calibration(ideal_calibration(width, height), paths["calib"])
    return paths
