"""Quick fake tip scenes for the detector's tests: a dark (or light) smooth curve with a free end
on a textured background, drawn with OpenCV. Not the real generator - just enough to learn on.

`write_fake_scenes` writes scene folders in the contract's layout (left.png, right.png,
stereo.yml with an ideal rig, truth.json with ``scenario`` and ``{view: {"tip_px": [x, y]}}``);
the right view is the left one shifted by a disparity, so the tips share a row.
"""
from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
from suturekit.framework.calibration import Calibration, save_calibration

SCENARIOS = ("light", "dark", "noise", "tissue")


def _background(rng: np.random.Generator, shape: tuple[int, int], scenario: str) -> np.ndarray:
    h, w = shape
    coarse = cv2.resize(rng.normal(0, 1, (h // 64 + 2, w // 64 + 2)).astype(np.float32), (w, h), interpolation=cv2.INTER_CUBIC)
    fine = cv2.resize(rng.normal(0, 1, (h // 6 + 2, w // 6 + 2)).astype(np.float32), (w, h), interpolation=cv2.INTER_LINEAR)
    if scenario == "light":
        grey = 0.8 + 0.04 * coarse
        colour = np.array([1.0, 1.0, 1.0])
    elif scenario == "dark":
        grey = 0.2 + 0.03 * coarse
        colour = np.array([1.0, 1.0, 1.0])
    elif scenario == "noise":
        grey = 0.65 + 0.06 * coarse + 0.08 * fine
        colour = np.array([0.9, 1.0, 1.05])
    else:  # tissue: pinkish, blotchy, streaky
        grey = 0.6 + 0.1 * coarse + 0.05 * fine
        colour = np.array([0.75, 0.8, 1.1])
    img = np.clip(grey[:, :, None] * colour[None, None, :], 0, 1)
    return img.astype(np.float32)


def _curve(rng: np.random.Generator, size: tuple[int, int]) -> np.ndarray:
    """A smooth random curve (N, 2) starting at its free end (row 0), inside the image."""
    w, h = size
    tip = np.array([rng.uniform(0.15, 0.85) * w, rng.uniform(0.15, 0.85) * h])
    heading = rng.uniform(0, 2 * np.pi)
    length = rng.uniform(0.25, 0.6) * min(w, h) * 1.5
    step = 2.0
    points = [tip]
    turn = 0.0
    for _ in range(int(length / step)):
        turn = 0.9 * turn + rng.normal(0, 0.02)
        heading += turn
        nxt = points[-1] + step * np.array([np.cos(heading), np.sin(heading)])
        if not (2 <= nxt[0] <= w - 3 and 2 <= nxt[1] <= h - 3):
            break
        points.append(nxt)
    return np.array(points)


def fake_tip_image(rng: np.random.Generator, size: tuple[int, int] = (640, 480), scenario: str = "light",
                   disparity: float = 0.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(left BGR uint8, right BGR uint8, tip (x, y) in the left image); the right tip is the left
    one shifted by -disparity in x."""
    w, h = size
    pad = int(abs(disparity)) + 4
    background = _background(rng, (h, w + 2 * pad), scenario)
    curve = _curve(rng, size)
    scale = w / 640.0
    thickness = max(1, round(rng.uniform(1.5, 3.0) * scale))
    value = 0.9 if scenario == "dark" else rng.uniform(0.05, 0.25)
    views = []
    for shift in (0.0, -disparity):
        canvas = background[:, pad - round(shift): pad - round(shift) + w].copy()
        layer = np.zeros((h * 4, w * 4), np.uint8)
        pts = np.round((curve + [shift, 0]) * 4 + 1.5).astype(np.int32)  # 4x supersampled, pixel-centre aligned
        cv2.polylines(layer, [pts], False, 255, thickness=thickness * 4, lineType=cv2.LINE_AA)
        # the far end enters the tissue: a small darker hole
        end = tuple(int(v) for v in pts[-1])
        cv2.circle(layer, end, thickness * 8, 160, -1, cv2.LINE_AA)
        alpha = cv2.resize(layer, (w, h), interpolation=cv2.INTER_AREA).astype(np.float32)[:, :, None] / 255.0
        img = canvas * (1 - alpha) + value * alpha
        img = img + rng.normal(0, 0.01, img.shape).astype(np.float32)
        views.append(np.clip(img * 255 + 0.5, 0, 255).astype(np.uint8))
    return views[0], views[1], curve[0].copy()


def ideal_calibration(width: int, height: int) -> Calibration:
    f = 1.2 * width
    K = np.array([[f, 0, (width - 1) / 2], [0, f, (height - 1) / 2], [0, 0, 1]])
    return Calibration(image_size=(width, height), K1=K, D1=np.zeros((1, 5)), K2=K.copy(), D2=np.zeros((1, 5)),
                       R=np.eye(3), T=np.array([[-60.0], [0.0], [0.0]]))


def write_fake_scenes(folder: Path, count: int, seed: int, size: tuple[int, int] = (640, 480),
                      scenarios: tuple[str, ...] = SCENARIOS) -> list[Path]:
    """``count`` scene folders ``folder/scene_0000`` ... (scenarios in turn)."""
    folder = Path(folder)
    scenes = []
    for i in range(count):
        rng = np.random.default_rng([seed, i])
        scenario = scenarios[i % len(scenarios)]
        disparity = float(rng.uniform(10, 40)) * size[0] / 640
        left, right, tip = fake_tip_image(rng, size, scenario, disparity)
        scene = folder / f"scene_{i:04d}"
        scene.mkdir(parents=True, exist_ok=True)
        cv2.imwrite(str(scene / "left.png"), left)
        cv2.imwrite(str(scene / "right.png"), right)
        save_calibration(ideal_calibration(*size), scene / "stereo.yml")
        truth = {"schema": "suturekit.truth/1", "scenario": scenario, "seed": seed,
                 "left": {"tip_px": tip.tolist()}, "right": {"tip_px": [tip[0] - disparity, tip[1]]}}
        (scene / "truth.json").write_text(json.dumps(truth))
        scenes.append(scene)
    return scenes
