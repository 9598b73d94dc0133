"""The camera after the lens: vignetting, optical blur, a Bayer sensor with shot and read noise,
demosaicing, the sRGB curve, 8-bit quantisation and optional JPEG artefacts."""
from __future__ import annotations

import cv2
import numpy as np

from .scenarios import Look

_LINEAR_LEVELS = 4096  # a 12-bit sensor


def _srgb_lut() -> np.ndarray:
    x = np.arange(_LINEAR_LEVELS, dtype=np.float64) / (_LINEAR_LEVELS - 1)
    s = np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1 / 2.4) - 0.055)
    return np.clip(np.round(s * 255.0), 0, 255).astype(np.uint8)


_SRGB = _srgb_lut()


def median_luminance(radiance: np.ndarray) -> float:
    """Median linear luminance of a subsample (what an auto-exposure would meter)."""
    sub = radiance[::7, ::7].reshape(-1, 3).astype(np.float64)
    return float(np.median(sub @ np.array([0.0722, 0.7152, 0.2126])))


def _smooth_chroma(bgr: np.ndarray, sigma: float = 1.0) -> np.ndarray:
    """What a camera's ISP does after bilinear demosaicing: blur the colour differences (not
    the brightness), which tames the colour zippering along thin high-contrast lines."""
    b, g, r = (c.astype(np.float32) for c in cv2.split(bgr))
    luma = 0.25 * b + 0.5 * g + 0.25 * r
    blue = cv2.GaussianBlur(b - luma, (0, 0), sigma)
    red = cv2.GaussianBlur(r - luma, (0, 0), sigma)
    b = luma + blue
    r = luma + red
    g = 2.0 * luma - 0.5 * (b + r)
    out = cv2.merge([b, g, r])
    return np.clip(out + 0.5, 0, _LINEAR_LEVELS - 1).astype(np.uint16)


def develop(radiance: np.ndarray, rays: np.ndarray, look: Look, gain: float, rng: np.random.Generator) -> np.ndarray:
    """(H, W, 3) uint8 BGR image from linear radiance: ``gain`` sets the exposure."""
    image = radiance * np.float32(gain)
    if look.blur_px > 0:
        image = cv2.GaussianBlur(image, (0, 0), look.blur_px, borderType=cv2.BORDER_REFLECT)
    vignette = None
    if look.vignetting > 0:  # smooth, so it commutes with the blur: applied after, on one channel
        rho_sq = rays[..., 0] ** 2 + rays[..., 1] ** 2
        natural = 1.0 / (1.0 + rho_sq) ** 2
        vignette = 1.0 - np.float32(look.vignetting) * (1.0 - natural)
    noisy = np.isfinite(look.full_well) or look.read_noise > 0
    shot = 1.0 / look.full_well if np.isfinite(look.full_well) else 0.0
    if look.style.bayer:
        # R G / G B photosites (OpenCV calls this pattern BayerBG)
        mosaic = np.empty(image.shape[:2], np.float32)
        mosaic[0::2, 0::2] = image[0::2, 0::2, 2]
        mosaic[0::2, 1::2] = image[0::2, 1::2, 1]
        mosaic[1::2, 0::2] = image[1::2, 0::2, 1]
        mosaic[1::2, 1::2] = image[1::2, 1::2, 0]
        if vignette is not None:
            mosaic *= vignette
        if noisy:
            sigma = np.sqrt(np.maximum(mosaic, 0.0) * np.float32(shot) + np.float32(look.read_noise ** 2))
            mosaic += sigma * rng.standard_normal(mosaic.shape, dtype=np.float32)
        levels = np.clip(mosaic * (_LINEAR_LEVELS - 1) + 0.5, 0, _LINEAR_LEVELS - 1).astype(np.uint16)
        linear = _smooth_chroma(cv2.cvtColor(levels, cv2.COLOR_BayerBG2BGR_EA), 1.5)
    else:
        if vignette is not None:
            image *= vignette[..., None]
        if noisy:
            sigma = np.sqrt(np.maximum(image, 0.0) * np.float32(shot) + np.float32(look.read_noise ** 2))
            image = image + sigma * rng.standard_normal(image.shape, dtype=np.float32)
        linear = np.clip(image * (_LINEAR_LEVELS - 1) + 0.5, 0, _LINEAR_LEVELS - 1).astype(np.uint16)
    out = _SRGB[linear]
    if look.jpeg_quality is not None:
        _, data = cv2.imencode(".jpg", out, [cv2.IMWRITE_JPEG_QUALITY, int(look.jpeg_quality)])
        out = cv2.imdecode(data, cv2.IMREAD_COLOR)
    return out
