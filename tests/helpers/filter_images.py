"""Helpers of the filter tests: sample images and a synthetic thread of known geometry."""

from __future__ import annotations

import functools

import numpy as np
import skimage.data
from suturekit.framework.imageops import to_gray


def line_image(
    width: float,
    centre: float = 40.3,
    angle_deg: float = 0.0,
    contrast: float = 0.3,
    background: float = 0.7,
    shape: tuple[int, int] = (64, 81),
) -> np.ndarray:
    """A dark straight line (float32 in [0, 1]) through (centre, shape[0] / 2).

    Each pixel is darkened by the fraction of it the line covers, measured across the line (exact
    for a vertical line, angle 0; a close approximation otherwise), so the centreline is known to
    sub-pixel precision: x = centre + tan(angle)·(y - shape[0] / 2).
    """
    yy, xx = np.mgrid[0 : shape[0], 0 : shape[1]].astype(np.float64)
    theta = np.deg2rad(angle_deg)
    distance = (xx - centre) * np.cos(theta) - (yy - shape[0] / 2) * np.sin(theta)
    coverage = np.clip(
        np.minimum(distance + 0.5, width / 2) - np.maximum(distance - 0.5, -width / 2), 0, 1
    )
    return (background - contrast * coverage).astype(np.float32)


def subpixel_peak(profile: np.ndarray) -> float:
    """Position of a 1-D profile's maximum, refined by a parabola through it and its neighbours."""
    i = int(np.argmax(profile))
    left, mid, right = (float(v) for v in profile[i - 1 : i + 2])
    curvature = left - 2 * mid + right
    return i + (0.5 * (left - right) / curvature if curvature < 0 else 0.0)


@functools.cache
def sample_gray(name: str) -> np.ndarray:
    """scikit-image's sample image as our grey float32 in [0, 1] (retina: its central 512x512)."""
    image = getattr(skimage.data, name)()
    if image.ndim == 3:
        image = np.ascontiguousarray(image[..., ::-1])  # RGB -> OpenCV's BGR
    gray = to_gray(image)
    if name == "retina":
        top, left = (gray.shape[0] - 512) // 2, (gray.shape[1] - 512) // 2
        gray = gray[top : top + 512, left : left + 512].copy()
    gray.setflags(write=False)
    return gray


def interior(image: np.ndarray, band: int) -> np.ndarray:
    return image[band : image.shape[0] - band, band : image.shape[1] - band]


def correlation(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.corrcoef(a.ravel().astype(np.float64), b.ravel().astype(np.float64))[0, 1])


SAMPLES = ("retina", "camera", "brick")
POLARITIES = ("dark", "bright")
