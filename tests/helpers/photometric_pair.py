"""The photometric matcher tests' stereo pair: a dark thread over a textured surface, its disparity
changing along it (`render`), and the left centreline (`left_points`)."""
from __future__ import annotations

import numpy as np

HEIGHT, WIDTH = 240, 320


def thread_x(y: np.ndarray) -> np.ndarray:
    """The left view's thread: a gentle S from row 30 to row 210."""
    return 150.0 + 0.25 * (y - 120) + 8.0 * np.sin(y / 30.0)


def true_disparity(y: np.ndarray) -> np.ndarray:
    """The thread's disparity changes along it (it leans out of the image plane)."""
    return 40.0 + 0.02 * (y - 120)


def background(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    return 0.6 + 0.08 * np.sin(x / 7.0) * np.cos(y / 11.0) + 0.05 * np.sin((x + 2 * y) / 5.0)


def render(view: str) -> np.ndarray:
    """A dark thread (Gaussian profile, σ 1.3 px) over a textured surface; in the right view the
    thread moves by its disparity and the surface, farther away, by 30 px."""
    y, x = np.mgrid[0:HEIGHT, 0:WIDTH].astype(np.float64)
    centre = thread_x(y) - (true_disparity(y) if view == "right" else 0.0)
    slope = np.gradient(thread_x(np.arange(HEIGHT, dtype=np.float64)))[:, None]
    distance = (x - centre) / np.sqrt(1 + slope**2)
    inside = (y >= 30) & (y <= 210)
    image = background(x + (30.0 if view == "right" else 0.0), y)
    image -= 0.35 * np.exp(-0.5 * (distance / 1.3) ** 2) * inside
    return (np.clip(image, 0, 1) * 255).round().astype(np.uint8)


def left_points() -> np.ndarray:
    y = np.arange(40.0, 200.0, 1.0)
    return np.column_stack([thread_x(y), y])
