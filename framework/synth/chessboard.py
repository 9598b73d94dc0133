"""Rendered chessboard stereo pairs, to test stereo calibration (``suturekit calibrate``).

A flat chessboard (``cols x rows`` INNER corners, squares of ``square_mm``, a white margin of one
square around the squares) is placed in the world by a pose, board frame -> left camera frame::

    X_left = R_board @ X_board + t_board,    X_board = (x, y, 0), the first inner corner at 0.

Rendering is exact in the geometry and approximate only in the photometry: each output pixel is
the mean of ``supersample x supersample`` samples (anti-aliasing); each sample's position in the
DISTORTED image is mapped back to its ideal ray (the inverse of the lens distortion, solved with
``cv2.undistortPoints`` to convergence), the ray is intersected with the board plane (a
homography), and the board's colour there is taken. That is an ideal pinhole render seen through
the lens by an inverse remap. A slight blur and Gaussian noise make it look like a camera image.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from scipy.interpolate import RectBivariateSpline

from ..calibration import Calibration

_UNDISTORT_CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-12)
_ray_cache: dict[tuple, np.ndarray] = {}
_GRID_STEP = 4

BLACK, WHITE, BACKGROUND = 35.0, 215.0, 110.0


@dataclass(frozen=True)
class Board:
    """A chessboard: ``cols x rows`` inner corners, ``square_mm`` squares."""

    cols: int
    rows: int
    square_mm: float

    def object_points(self) -> np.ndarray:
        """The inner corners (cols * rows, 3) in the board frame, row by row (OpenCV's order)."""
        xs, ys = np.meshgrid(np.arange(self.cols), np.arange(self.rows))
        return np.column_stack([xs.ravel(), ys.ravel(), np.zeros(xs.size)]) * self.square_mm

    def outline(self) -> np.ndarray:
        """The four corners (4, 3) of the white sheet, board frame."""
        s = self.square_mm
        x0, y0, x1, y1 = -2 * s, -2 * s, (self.cols + 1) * s, (self.rows + 1) * s
        return np.array([[x0, y0, 0], [x1, y0, 0], [x1, y1, 0], [x0, y1, 0]], np.float64)

    def intensity(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Grey level at board coordinates (mm): squares, white margin, background beyond."""
        s = self.square_mm
        i, j = np.floor(x / s), np.floor(y / s)
        in_squares = (i >= -1) & (i <= self.cols - 1) & (j >= -1) & (j <= self.rows - 1)
        in_sheet = (x >= -2 * s) & (x <= (self.cols + 1) * s) & (y >= -2 * s) & (y <= (self.rows + 1) * s)
        # The square at (-1, -1) (the top-left one) is black.
        dark = ((i + j) % 2) == 0
        return np.where(in_squares, np.where(dark, BLACK, WHITE), np.where(in_sheet, WHITE, BACKGROUND))


def _view_camera(calib: Calibration, view: str) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(K, D, R, T) of ``view``: X_view = R @ X_left + T."""
    if view == "left":
        return calib.K1, calib.D1, np.eye(3), np.zeros((3, 1))
    return calib.K2, calib.D2, calib.R, calib.T.reshape(3, 1)


def _sample_rays(calib: Calibration, view: str, supersample: int) -> np.ndarray:
    """Ideal normalised coordinates (h*ss, w*ss, 2) float32 of the sub-pixel samples (cached).

    The inverse distortion is solved exactly on a grid every `_GRID_STEP` pixels and
    interpolated (bicubic spline) in between: the map is smooth, so that costs < 1e-4 px."""
    key = (calib.key(), view, supersample)
    if key not in _ray_cache:
        K, D, _, _ = _view_camera(calib, view)
        w, h = calib.image_size
        step = _GRID_STEP
        grid_x = np.arange(-2 * step, w + 2 * step, step, dtype=np.float64)
        grid_y = np.arange(-2 * step, h + 2 * step, step, dtype=np.float64)
        gx, gy = np.meshgrid(grid_x, grid_y)
        coarse = cv2.undistortPoints(np.column_stack([gx.ravel(), gy.ravel()]).reshape(-1, 1, 2), K, D,
                                     criteria=_UNDISTORT_CRITERIA).reshape(gx.shape[0], gx.shape[1], 2)
        offsets = (np.arange(supersample) + 0.5) / supersample - 0.5
        xs = (np.arange(w)[:, None] + offsets[None, :]).ravel()
        ys = (np.arange(h)[:, None] + offsets[None, :]).ravel()
        rays = np.stack([RectBivariateSpline(grid_y, grid_x, coarse[..., k])(ys, xs) for k in range(2)], axis=-1)
        rays = rays.astype(np.float32)
        if len(_ray_cache) >= 4:
            _ray_cache.pop(next(iter(_ray_cache)))
        _ray_cache[key] = rays
    return _ray_cache[key]


def _pixel_box(calib: Calibration, view: str, board: Board, R_cam: np.ndarray, t_cam: np.ndarray) -> tuple[int, int, int, int]:
    """(x0, y0, x1, y1), exclusive ends: the pixels the sheet may cover in ``view`` (with a margin)."""
    K, D, _, _ = _view_camera(calib, view)
    corners = board.outline()
    edges = np.concatenate([np.linspace(corners[k], corners[(k + 1) % 4], 64) for k in range(4)])
    w, h = calib.image_size
    if np.any(edges @ R_cam[2] + t_cam[2, 0] <= 0):
        return 0, 0, w, h  # partly behind the camera: do not guess
    px, _ = cv2.projectPoints(edges, cv2.Rodrigues(R_cam)[0], t_cam, K, D)
    px = px.reshape(-1, 2)
    x0, y0 = np.floor(px.min(axis=0)).astype(int) - 4
    x1, y1 = np.ceil(px.max(axis=0)).astype(int) + 5
    return max(x0, 0), max(y0, 0), min(max(x1, 0), w), min(max(y1, 0), h)


def render_view(
    calib: Calibration,
    view: str,
    board: Board,
    rvec: np.ndarray,
    tvec: np.ndarray,
    *,
    rng: np.random.Generator,
    supersample: int = 3,
    blur_sigma: float = 0.5,
    noise_sigma: float = 1.5,
) -> np.ndarray:
    """One view (uint8, h x w) of the board at pose (rvec, tvec): board frame -> left camera."""
    _, _, R_view, T_view = _view_camera(calib, view)
    R_board = cv2.Rodrigues(np.asarray(rvec, np.float64).reshape(3, 1))[0]
    t_board = np.asarray(tvec, np.float64).reshape(3, 1)
    R_cam = R_view @ R_board  # board -> this camera
    t_cam = R_view @ t_board + T_view
    # Board (x, y, 1) -> ideal normalised image point: H = [r1 r2 t]; its inverse maps rays back.
    H = np.column_stack([R_cam[:, 0], R_cam[:, 1], t_cam[:, 0]])
    H_inv = np.linalg.inv(H)
    w, h = calib.image_size
    image = np.full((h, w), BACKGROUND)
    x0, y0, x1, y1 = _pixel_box(calib, view, board, R_cam, t_cam)
    if x1 > x0 and y1 > y0:
        ss = supersample
        rays = _sample_rays(calib, view, ss)[y0 * ss:y1 * ss, x0 * ss:x1 * ss].astype(np.float64)
        rx, ry = rays[..., 0], rays[..., 1]
        bx = H_inv[0, 0] * rx + H_inv[0, 1] * ry + H_inv[0, 2]
        by = H_inv[1, 0] * rx + H_inv[1, 1] * ry + H_inv[1, 2]
        bw = H_inv[2, 0] * rx + H_inv[2, 1] * ry + H_inv[2, 2]
        # The ray meets the plane in front of the camera where the depth along it is positive.
        normal = R_cam[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            depth = (normal @ t_cam[:, 0]) / (normal[0] * rx + normal[1] * ry + normal[2])
            value = board.intensity(bx / bw, by / bw)
        value = np.where(np.isfinite(depth) & (depth > 0), value, BACKGROUND)
        image[y0:y1, x0:x1] = value.reshape(y1 - y0, ss, x1 - x0, ss).mean(axis=(1, 3))
    if blur_sigma > 0:
        image = cv2.GaussianBlur(image, (0, 0), blur_sigma)
    image = image + rng.normal(0.0, noise_sigma, image.shape)
    return np.clip(np.rint(image), 0, 255).astype(np.uint8)


def render_pair(
    calib: Calibration, board: Board, rvec: np.ndarray, tvec: np.ndarray, *, seed: int = 0, **kwargs
) -> tuple[np.ndarray, np.ndarray]:
    """(left, right) uint8 images of the board at pose (rvec, tvec) (see `render_view`)."""
    rng = np.random.default_rng(seed)
    return tuple(render_view(calib, v, board, rvec, tvec, rng=rng, **kwargs) for v in ("left", "right"))  # type: ignore[return-value]


def _visible(calib: Calibration, board: Board, rvec: np.ndarray, tvec: np.ndarray, margin_px: float) -> bool:
    w, h = calib.image_size
    for view in ("left", "right"):
        K, D, R_view, T_view = _view_camera(calib, view)
        R_board = cv2.Rodrigues(rvec.reshape(3, 1))[0]
        R_cam = R_view @ R_board
        t_cam = R_view @ tvec.reshape(3, 1) + T_view
        corners = board.outline() @ R_cam.T + t_cam.T
        if np.any(corners[:, 2] <= 0):
            return False
        px, _ = cv2.projectPoints(board.outline(), cv2.Rodrigues(R_cam)[0], t_cam, K, D)
        px = px.reshape(-1, 2)
        if np.any(px < margin_px) or np.any(px[:, 0] > w - 1 - margin_px) or np.any(px[:, 1] > h - 1 - margin_px):
            return False
    return True


def random_poses(
    calib: Calibration,
    board: Board,
    count: int,
    *,
    seed: int = 0,
    distance_mm: tuple[float, float] = (250.0, 450.0),
    max_tilt_deg: float = 35.0,
    margin_px: float = 10.0,
) -> list[tuple[np.ndarray, np.ndarray]]:
    """``count`` board poses (rvec, tvec), board -> left camera, with the whole sheet in both
    views: tilted up to ``max_tilt_deg`` about both axes in the plane, turned freely but a little
    in-plane, at ``distance_mm`` in front of the midpoint between the cameras."""
    rng = np.random.default_rng(seed)
    centre_right = (-calib.R.T @ calib.T).ravel()
    midpoint = 0.5 * centre_right
    poses: list[tuple[np.ndarray, np.ndarray]] = []
    middle = np.array([(board.cols - 1) / 2, (board.rows - 1) / 2, 0.0]) * board.square_mm
    for _ in range(2000):
        if len(poses) == count:
            break
        tilt = np.deg2rad(rng.uniform(-max_tilt_deg, max_tilt_deg, 2))
        spin = np.deg2rad(rng.uniform(-15, 15))
        R = cv2.Rodrigues(np.array([tilt[0], tilt[1], 0.0]))[0] @ cv2.Rodrigues(np.array([0.0, 0.0, spin]))[0]
        distance = rng.uniform(*distance_mm)
        target = midpoint + np.array([rng.uniform(-0.15, 0.15), rng.uniform(-0.1, 0.1), 1.0]) * distance
        tvec = target - R @ middle
        rvec = cv2.Rodrigues(R)[0].ravel()
        if _visible(calib, board, rvec, tvec, margin_px):
            poses.append((rvec, tvec))
    if len(poses) < count:
        raise ValueError(f"only {len(poses)} of {count} board poses fit in both views; move the board or shrink it")
    return poses
