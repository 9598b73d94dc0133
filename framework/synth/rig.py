"""The synthetic stereo rig: two distorted pinhole cameras and their exact projections.

Convention (the contract's): ``X_right = R @ X_left + T`` with ``T`` in millimetres; the right
camera sits to the right of the left one, so ``T[0] < 0``. Each camera has OpenCV's model
(``K``, ``D = (k1, k2, p1, p2, k3=0)``). The rig converges a little (toe-in) and rolls a little, so
the pair is not rectified as it comes and rectification matters.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from ..calibration import Calibration

# cv2.undistortPoints runs five fixed iterations unless told to converge (OpenCV >= 4.x docs).
UNDISTORT_CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-12)
# Ranges of the paper-like rig (see the module docstring of `scene`).
FOCAL_RANGE_PX = (1400.0, 3000.0)
BASELINE_RANGE_MM = (40.0, 80.0)
WORKING_DISTANCE_RANGE_MM = (150.0, 320.0)
MM_PER_PX_RANGE = (0.05, 0.15)
REFERENCE_WIDTH_PX = 1280  # focal ranges are for >= 1280 px wide images; smaller ones scale down
_GRID_STEP_PX = 8  # undistortion is solved exactly on this grid, then interpolated (< 0.01 px)


@dataclass(frozen=True)
class CameraView:
    """One camera: intrinsics ``K``, distortion ``D`` (1x5) and pose ``X_cam = R @ X_left + t``."""

    K: np.ndarray
    D: np.ndarray
    R: np.ndarray
    t: np.ndarray
    size: tuple[int, int]  # (width, height)

    @property
    def centre_in_left(self) -> np.ndarray:
        """The camera's optical centre in the left camera's frame (mm)."""
        return -self.R.T @ self.t

    @property
    def focal_px(self) -> float:
        return float(self.K[0, 0])

    def to_camera(self, points_left: np.ndarray) -> np.ndarray:
        """(N, 3) points from the left camera's frame into this camera's frame."""
        return np.asarray(points_left, np.float64) @ self.R.T + self.t

    def project(self, points_left: np.ndarray) -> np.ndarray:
        """(N, 2) pixels of (N, 3) left-frame points in the ORIGINAL (distorted) image.

        Uses ``cv2.projectPoints`` with the full distortion model, as the truth files do.
        """
        points = np.ascontiguousarray(points_left, np.float64).reshape(-1, 1, 3)
        rvec, _ = cv2.Rodrigues(self.R)
        pixels, _ = cv2.projectPoints(points, rvec, self.t.reshape(3, 1), self.K, self.D)
        return pixels.reshape(-1, 2)

    def project_ideal(self, points_left: np.ndarray) -> np.ndarray:
        """(N, 2) pixels of the ideal (undistorted) pinhole image with the same ``K``."""
        cam = self.to_camera(points_left)
        x = cam[:, 0] / cam[:, 2]
        y = cam[:, 1] / cam[:, 2]
        K = self.K
        return np.stack([K[0, 0] * x + K[0, 1] * y + K[0, 2], K[1, 1] * y + K[1, 2]], axis=1)

    def normalized_rays(self) -> np.ndarray:
        """(H, W, 2) float32: for each pixel of the distorted image, its undistorted normalized
        coordinates (x/z, y/z) - the inverse of the distortion model, per pixel.

        Solved to convergence with ``cv2.undistortPoints`` on an 8 px grid and interpolated
        bilinearly (distortion is smooth: the interpolation error is below 0.01 px).
        """
        width, height = self.size
        step, pad = _GRID_STEP_PX, 2
        nx = -(-width // step) + 2 * pad
        ny = -(-height // step) + 2 * pad
        # grid sample i sits where cv2.resize puts the centre of source cell i
        xs = (np.arange(nx) + 0.5) * step - 0.5 - pad * step
        ys = (np.arange(ny) + 0.5) * step - 0.5 - pad * step
        grid = np.stack(np.meshgrid(xs, ys), axis=-1).reshape(-1, 1, 2)
        normalized = cv2.undistortPoints(grid, self.K, self.D, None, None, None, UNDISTORT_CRITERIA)
        coarse = normalized.reshape(ny, nx, 2).astype(np.float32)
        fine = cv2.resize(coarse, (nx * step, ny * step), interpolation=cv2.INTER_LINEAR)
        return np.ascontiguousarray(fine[pad * step: pad * step + height, pad * step: pad * step + width])

    def ideal_pixels(self, rays: np.ndarray) -> np.ndarray:
        """(H, W, 2) float32 ideal-image pixel of every distorted pixel, from `normalized_rays`."""
        K = self.K.astype(np.float32)
        out = np.empty_like(rays)
        out[..., 0] = K[0, 0] * rays[..., 0] + K[0, 1] * rays[..., 1] + K[0, 2]
        out[..., 1] = K[1, 1] * rays[..., 1] + K[1, 2]
        return out


@dataclass(frozen=True)
class StereoRig:
    """The left camera (identity pose) and the right camera (``R``, ``T``)."""

    left: CameraView
    right: CameraView

    def calibration(self) -> Calibration:
        return Calibration(
            image_size=self.left.size,
            K1=self.left.K.copy(), D1=self.left.D.reshape(1, -1).copy(),
            K2=self.right.K.copy(), D2=self.right.D.reshape(1, -1).copy(),
            R=self.right.R.copy(), T=self.right.t.reshape(3, 1).copy(),
        )

    def views(self) -> dict[str, CameraView]:
        return {"left": self.left, "right": self.right}


def focal_range_px(size: tuple[int, int]) -> tuple[float, float]:
    """The focal range for an image size: 1400-3000 px at >= 1280 px wide, scaled below that."""
    scale = min(1.0, size[0] / REFERENCE_WIDTH_PX)
    return FOCAL_RANGE_PX[0] * scale, FOCAL_RANGE_PX[1] * scale


def choose_focal_and_distance(rng: np.random.Generator, size: tuple[int, int], mm_per_px: float) -> tuple[float, float]:
    """A focal length (px) and working distance (mm) with ``distance / focal = mm_per_px``.

    Both stay inside their ranges where the ranges allow it (they do for 0.05-0.15 mm/px at
    >= 1280 px wide); small test images get the focal that keeps the distance nearest its range.
    """
    f_lo, f_hi = focal_range_px(size)
    z_lo, z_hi = WORKING_DISTANCE_RANGE_MM
    lo = max(f_lo, z_lo / mm_per_px)
    hi = min(f_hi, z_hi / mm_per_px)
    if lo <= hi:
        focal = float(rng.uniform(lo, hi))
    else:
        focal = float(np.clip(np.sqrt(z_lo * z_hi) / mm_per_px, f_lo, f_hi))
    return focal, focal * mm_per_px


def _intrinsics(rng: np.random.Generator, size: tuple[int, int], focal: float) -> tuple[np.ndarray, np.ndarray]:
    width, height = size
    fx = focal
    fy = focal * rng.uniform(0.997, 1.003)
    cx = (width - 1) / 2 + rng.uniform(-0.04, 0.04) * width
    cy = (height - 1) / 2 + rng.uniform(-0.04, 0.04) * height
    K = np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
    k1 = rng.uniform(-0.20, 0.05)
    k2 = rng.uniform(-0.05, 0.15)
    p1, p2 = rng.uniform(-1.5e-3, 1.5e-3, size=2)
    D = np.array([[k1, k2, p1, p2, 0.0]])
    return K, D


def _rotation(axis: int, angle: float) -> np.ndarray:
    rvec = np.zeros(3)
    rvec[axis] = angle
    return cv2.Rodrigues(rvec)[0]


def sample_rig(rng: np.random.Generator, size: tuple[int, int], focal_px: float, working_distance_mm: float) -> StereoRig:
    """A random converging rig for a scene at ``working_distance_mm`` in front of the left camera.

    Baseline 40-80 mm (at most 0.3 of the working distance), the right camera toed in so its axis
    crosses the left one at 0.9-1.3 times the working distance (plus a random 0-1 degree), with a
    random roll and pitch of up to 1.5 and 1 degrees and a millimetre of vertical/depth offset.
    """
    K1, D1 = _intrinsics(rng, size, focal_px)
    K2, D2 = _intrinsics(rng, size, focal_px * rng.uniform(0.98, 1.02))
    b_lo, b_hi = BASELINE_RANGE_MM
    b_hi = max(b_lo, min(b_hi, 0.3 * working_distance_mm))
    baseline = rng.uniform(b_lo, b_hi)
    centre_right = np.array([baseline, rng.uniform(-1.0, 1.0), rng.uniform(-1.0, 1.0)])
    convergence = working_distance_mm * rng.uniform(0.9, 1.3)
    toe_in = np.arctan2(baseline, convergence) + np.deg2rad(rng.uniform(-0.5, 0.5))
    roll = np.deg2rad(rng.uniform(-1.5, 1.5))
    pitch = np.deg2rad(rng.uniform(-1.0, 1.0))
    # columns: the right camera's axes in the left frame; its optical axis turns towards -x
    axes_in_left = _rotation(1, -toe_in) @ _rotation(0, pitch) @ _rotation(2, roll)
    R = axes_in_left.T
    T = -R @ centre_right
    left = CameraView(K=K1, D=D1, R=np.eye(3), t=np.zeros(3), size=tuple(size))
    right = CameraView(K=K2, D=D2, R=R, t=T, size=tuple(size))
    return StereoRig(left=left, right=right)
