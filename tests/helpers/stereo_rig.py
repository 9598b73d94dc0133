"""A realistic synthetic stereo rig and thread curves for the stereo, matcher and reconstruction tests.

The rig: f ~ 2000 px, 1920x1080, 60 mm baseline, a little toe-in, tilt and roll, and lens
distortion on both cameras. Curves are smooth 3D polylines about 200 mm in front of the rig,
sampled densely enough that their polyline length is the curve's length to 1e-6.
"""
from __future__ import annotations

import cv2
import numpy as np
from suturekit.framework.calibration import Calibration


def rotation(rx_deg: float = 0.0, ry_deg: float = 0.0, rz_deg: float = 0.0) -> np.ndarray:
    rx, ry, rz = np.deg2rad([rx_deg, ry_deg, rz_deg])
    Rx = np.array([[1, 0, 0], [0, np.cos(rx), -np.sin(rx)], [0, np.sin(rx), np.cos(rx)]])
    Ry = np.array([[np.cos(ry), 0, np.sin(ry)], [0, 1, 0], [-np.sin(ry), 0, np.cos(ry)]])
    Rz = np.array([[np.cos(rz), -np.sin(rz), 0], [np.sin(rz), np.cos(rz), 0], [0, 0, 1]])
    return Rz @ Ry @ Rx


def make_calibration(
    size=(1920, 1080), focal=2000.0, baseline_mm=60.0, toe_in_deg=4.0, tilt_deg=0.6, roll_deg=0.8
) -> Calibration:
    """Left camera at the origin; the right one ``baseline_mm`` to its right, turned toward it."""
    w, h = size
    K1 = np.array([[focal, 0, w / 2 - 0.5 + 7.3], [0, focal * 1.0005, h / 2 - 0.5 - 4.1], [0, 0, 1]])
    K2 = np.array([[focal * 1.004, 0, w / 2 - 0.5 - 5.2], [0, focal * 1.0049, h / 2 - 0.5 + 3.7], [0, 0, 1]])
    D1 = np.array([[-0.12, 0.09, 0.0004, -0.0003, -0.02]])
    D2 = np.array([[-0.10, 0.07, -0.0002, 0.0005, 0.01]])
    camera_to_left = rotation(tilt_deg, -toe_in_deg, roll_deg)  # right camera's axes, left frame
    centre = np.array([baseline_mm, 0.4, -0.8])
    R = camera_to_left.T
    T = (-R @ centre).reshape(3, 1)
    return Calibration(image_size=(w, h), K1=K1, D1=D1, K2=K2, D2=D2, R=R, T=T)


def project(calib: Calibration, points_mm: np.ndarray, view: str) -> np.ndarray:
    """Original (distorted) pixels of 3D points given in the left camera frame."""
    pts = np.asarray(points_mm, np.float64).reshape(-1, 1, 3)
    if view == "left":
        rvec, tvec, K, D = np.zeros(3), np.zeros(3), calib.K1, calib.D1
    else:
        rvec, tvec, K, D = cv2.Rodrigues(calib.R)[0], calib.T.ravel(), calib.K2, calib.D2
    px, _ = cv2.projectPoints(pts, rvec, tvec, K, D)
    return px.reshape(-1, 2)


def resample_by_arc(points: np.ndarray, n: int) -> np.ndarray:
    seg = np.linalg.norm(np.diff(points, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    t = np.linspace(0.0, s[-1], n)
    return np.column_stack([np.interp(t, s, points[:, k]) for k in range(points.shape[1])])


def curve_length(points: np.ndarray) -> float:
    return float(np.linalg.norm(np.diff(points, axis=0), axis=1).sum())


def random_thread(seed: int, length_mm: float = 100.0, depth_mm: float = 200.0) -> np.ndarray:
    """A smooth random 3D thread of ``length_mm``, ~``depth_mm`` in front of the rig, tip first."""
    rng = np.random.default_rng(seed)
    t = np.linspace(0.0, 1.0, 20001)
    # A random smooth direction field: heading and climb angles as low-order Fourier series.
    heading = rng.uniform(0, 2 * np.pi) + sum(
        rng.normal(0, 1.6 / k) * np.sin(2 * np.pi * k * t + rng.uniform(0, 2 * np.pi)) for k in range(1, 4)
    )
    climb = sum(rng.normal(0, 0.35 / k) * np.sin(2 * np.pi * k * t + rng.uniform(0, 2 * np.pi)) for k in range(1, 3))
    direction = np.column_stack([np.cos(heading) * np.cos(climb), np.sin(heading) * np.cos(climb), np.sin(climb)])
    steps = direction[:-1] * (length_mm / (len(t) - 1))
    pts = np.vstack([np.zeros(3), np.cumsum(steps, axis=0)])
    pts -= pts.mean(axis=0)
    # The scene plane faces the cameras, tilted a little; centred between them.
    tilt = rotation(rng.uniform(-25, 25), rng.uniform(-20, 20), 0)
    return pts @ tilt.T + np.array([30.0, rng.uniform(-5, 5), depth_mm])


def densify_for_pixels(points_mm: np.ndarray, calib: Calibration, step_px: float = 1.0) -> np.ndarray:
    """Resample a 3D polyline so that its left-image samples are about ``step_px`` apart."""
    px = project(calib, points_mm, "left")
    image_len = curve_length(px)
    n = max(int(np.ceil(image_len / step_px)) + 1, 2)
    return resample_by_arc(points_mm, n)
