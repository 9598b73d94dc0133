"""Stereo rectification: the geometry every stereo stage shares (Section IV-C).

The paper matches key points "well aligned in the rectified stereo-camera" (same image row in both
views) and triangulates them with eq. 23. `Rectification` holds that rectified geometry, computed
from a contract calibration with ``cv2.stereoRectify``:

- rectified images (``rectify_image``) for the per-view stages,
- point maps between original (distorted) and rectified pixels (``to_rect`` / ``to_original``),
- the rectified projections ``P1, P2`` and ``Q`` (used by `suturekit.framework.reconstruct`),
- ``rectified_to_left_camera`` to bring triangulated points back to the frame of ``K1``.

Rectified images have the size of the originals. ``alpha`` is ``cv2.stereoRectify``'s free scaling:
0 zooms in until every rectified pixel is valid (cropping the border of the field of view), 1
keeps every original pixel in view (with an invalid margin where the views do not overlap).
The default, `DEFAULT_ALPHA` = 1, keeps the whole field of view, so a thread near the image
border stays visible after rectification; the invalid margin is filled by replicating the border
(``BORDER_REPLICATE``), so it never shows black edges that a ridge filter would take for a thread.
The price is resolution on converging rigs: rectification turns both views towards each other's
baseline, and fitting both whole views into one frame of the original size shrinks the focal
length (by ~10 % at 4 degrees of toe-in, ~35 % for the synthetic scenes' ~10 degrees), while
alpha = 0 can zoom in several times and crop most of the thread. The rectified camera is sized
here, not by OpenCV: ``cv2.stereoRectify`` finds the views' extent from a handful of undistorted
border points and returns a negative or tiny focal length where the distortion model does not
invert there; we use many border points and drop those whose round trip fails (alpha = -1
keeps OpenCV's own choice).

Objects are cached (an LRU of a few entries keyed by calibration, image size and alpha), so
``Rectification.from_calibration`` is cheap to call once per stereo pair.
"""
from __future__ import annotations

import threading
from collections import OrderedDict
from dataclasses import dataclass, field

import cv2
import numpy as np

from .calibration import Calibration
from .errors import UsageError

DEFAULT_ALPHA = 1.0
"""Keep the whole field of view (see the module docstring)."""

VIEWS = ("left", "right")

_CACHE_SIZE = 4
_cache: OrderedDict[tuple, Rectification] = OrderedDict()
_cache_lock = threading.Lock()

# The iterative undistortion in cv2.undistortPoints stops after 5 steps by default, which leaves
# a few hundredths of a pixel near the corners of a strongly distorted image.
_UNDISTORT_CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-12)


def _as_points(points: np.ndarray, what: str = "points") -> np.ndarray:
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim == 1 and pts.shape == (2,):
        pts = pts.reshape(1, 2)
    if pts.ndim != 2 or pts.shape[1] != 2:
        raise ValueError(f"{what} must be an (N, 2) array of pixel positions, got shape {pts.shape}")
    return pts


def _check_view(view: str) -> int:
    if view not in VIEWS:
        raise ValueError(f"view must be 'left' or 'right', got {view!r}")
    return VIEWS.index(view)


@dataclass(eq=False)
class Rectification:
    """The rectified geometry of a calibrated stereo pair (see the module docstring).

    ``R1``/``R2`` rotate the original left/right camera frames into the rectified ones, ``P1``/``P2``
    are the 3x4 rectified projections (``P2[0, 3] = f * Tx``), ``Q`` the 4x4 disparity-to-depth map,
    all as ``cv2.stereoRectify`` returns them (with ``CALIB_ZERO_DISPARITY``: both views share the
    principal point, so disparity is simply ``x_left - x_right``).
    """

    calibration: Calibration
    size: tuple[int, int]  # (width, height) of the rectified (and original) images
    alpha: float
    R1: np.ndarray
    R2: np.ndarray
    P1: np.ndarray
    P2: np.ndarray
    Q: np.ndarray
    valid_roi: tuple[tuple[int, int, int, int], tuple[int, int, int, int]]  # (x, y, w, h) per view
    _K: tuple[np.ndarray, np.ndarray] = field(repr=False, default=None)  # original intrinsics at `size`
    _maps: dict = field(default_factory=dict, repr=False)
    _valid: dict = field(default_factory=dict, repr=False)
    _lock: threading.Lock = field(default_factory=threading.Lock, repr=False)
    # one per view: the two views' maps are computed at once (13 ms each at 1920x1080)
    _map_locks: tuple[threading.Lock, threading.Lock] = field(
        default_factory=lambda: (threading.Lock(), threading.Lock()), repr=False
    )

    # ------------------------------------------------------------------------------ construction
    @classmethod
    def from_calibration(
        cls, calib: Calibration, alpha: float = DEFAULT_ALPHA, image_size: tuple[int, int] | None = None
    ) -> Rectification:
        """The rectification of ``calib`` (cached).

        ``image_size`` (width, height) defaults to the calibration's. A different size is allowed
        only for images resized from the calibrated ones (the same aspect ratio): the intrinsics
        are scaled to it. ``alpha`` in [0, 1] (see the module docstring), or -1 for OpenCV's
        own choice.
        """
        if not (0.0 <= float(alpha) <= 1.0 or float(alpha) == -1.0):
            raise ValueError(f"alpha must be in [0, 1] or -1, got {alpha}")
        size = tuple(int(v) for v in (image_size or calib.image_size))
        key = (calib.key(), size, float(alpha))
        with _cache_lock:
            hit = _cache.get(key)
            if hit is not None:
                _cache.move_to_end(key)
                return hit
        rect = cls._compute(calib, float(alpha), size)
        with _cache_lock:
            _cache[key] = rect
            _cache.move_to_end(key)
            while len(_cache) > _CACHE_SIZE:
                _cache.popitem(last=False)
        return rect

    @classmethod
    def _compute(cls, calib: Calibration, alpha: float, size: tuple[int, int]) -> Rectification:
        K1, K2 = _scaled_intrinsics(calib, size)
        D1, D2 = calib.D1, calib.D2
        R1, R2, P1, P2, Q, roi1, roi2 = cv2.stereoRectify(
            K1, D1, K2, D2, size, calib.R, calib.T,
            flags=cv2.CALIB_ZERO_DISPARITY, alpha=alpha, newImageSize=size,
        )
        if abs(P2[1, 3]) > abs(P2[0, 3]):
            raise UsageError(
                "calibration: the cameras are stacked vertically; suturekit needs a side-by-side "
                "(horizontal baseline) stereo rig"
            )
        if alpha >= 0:
            # OpenCV finds the rectified view's extent by undistorting a few border points and
            # fails where the distortion model does not invert there (a negative or tiny focal
            # length on strongly distorted or converged rigs); we size it on many checked points.
            K_rect, roi1, roi2 = _rectified_camera((K1, K2), (D1, D2), (R1, R2), size, alpha)
            tx = P2[0, 3] / P2[0, 0]  # the rectified baseline (negative: right camera on the right)
            P1 = np.column_stack([K_rect, np.zeros(3)])
            P2 = np.column_stack([K_rect, K_rect @ np.array([tx, 0.0, 0.0])])
            f, cx, cy = K_rect[0, 0], K_rect[0, 2], K_rect[1, 2]
            Q = np.array([[1.0, 0, 0, -cx], [0, 1.0, 0, -cy], [0, 0, 0, f], [0, 0, -1.0 / tx, 0]])
        if not P1[0, 0] > 0:
            raise UsageError("calibration: rectification failed (no positive focal length); check the calibration")
        return cls(
            calibration=calib, size=size, alpha=alpha,
            R1=R1, R2=R2, P1=P1, P2=P2, Q=Q,
            valid_roi=(tuple(int(v) for v in roi1), tuple(int(v) for v in roi2)),
            _K=(K1, K2),
        )

    # ---------------------------------------------------------------------------- the geometry
    @property
    def focal_px(self) -> float:
        """The rectified focal length F of eq. 23, pixels (both views share it)."""
        return float(self.P1[0, 0])

    @property
    def baseline_mm(self) -> float:
        """The baseline b of eq. 23, millimetres (the distance between the optical centres)."""
        return float(abs(self.P2[0, 3]) / self.P2[0, 0])

    def camera_matrix(self, view: str) -> np.ndarray:
        """The rectified 3x3 camera matrix of ``view`` ("left" or "right")."""
        P = (self.P1, self.P2)[_check_view(view)]
        return P[:, :3].copy()

    def _original(self, view: str) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        i = _check_view(view)
        K = self._K[i]
        D = (self.calibration.D1, self.calibration.D2)[i]
        R = (self.R1, self.R2)[i]
        P = (self.P1, self.P2)[i]
        return K, D, R, P

    # ------------------------------------------------------------------------------ images
    def maps(self, view: str) -> tuple[np.ndarray, np.ndarray]:
        """The (map_x, map_y) remap tables of ``view``: rectified pixel -> original pixel."""
        with self._map_locks[_check_view(view)]:
            if view not in self._maps:
                K, D, R, P = self._original(view)
                self._maps[view] = cv2.initUndistortRectifyMap(K, D, R, P, self.size, cv2.CV_32FC1)
            return self._maps[view]

    def valid_mask(self, view: str, margin: int = 2) -> np.ndarray:
        """Bool HxW: the rectified pixels that show the original image, ``margin`` px inside
        (the rest is the replicated border, where a line touching the image edge is smeared into
        a long straight streak that a ridge filter would answer like a thread). Cached."""
        key = (view, int(margin))
        with self._lock:
            cached = self._valid.get(key)
        if cached is not None:
            return cached
        map_x, map_y = self.maps(view)
        w, h = self.size
        # 0 <= map <= size - 1 (NaN outside), as OpenCV's uint8 0/255 masks: a few times quicker
        # than numpy's four comparisons and bool temporaries, and eroded as they are
        inside = cv2.inRange(map_x, 0, w - 1)
        cv2.bitwise_and(inside, cv2.inRange(map_y, 0, h - 1), dst=inside)
        if margin > 0:
            inside = cv2.erode(inside, np.ones((2 * margin + 1, 2 * margin + 1), np.uint8))
        valid = inside != 0
        valid.setflags(write=False)
        with self._lock:
            self._valid[key] = valid
        return valid

    def valid_box(self, view: str, margin: int = 2) -> tuple[int, int, int, int]:
        """The box (x0, y0, x1, y1), ``x1``/``y1`` exclusive, around `valid_mask` (the whole
        image when no pixel is valid). Cached."""
        key = ("box", view, int(margin))
        with self._lock:
            cached = self._valid.get(key)
        if cached is not None:
            return cached
        valid = self.valid_mask(view, margin)
        rows, cols = np.flatnonzero(valid.any(axis=1)), np.flatnonzero(valid.any(axis=0))
        w, h = self.size
        box = (0, 0, w, h) if len(rows) == 0 else (int(cols[0]), int(rows[0]), int(cols[-1]) + 1, int(rows[-1]) + 1)
        with self._lock:
            self._valid[key] = box
        return box

    def rectify_image(self, image: np.ndarray, view: str) -> np.ndarray:
        """The rectified image of ``view`` (bilinear; the border replicated, never black)."""
        h, w = image.shape[:2]
        if (w, h) != self.size:
            raise ValueError(f"{view} image is {w}x{h}, the rectification is for {self.size[0]}x{self.size[1]}")
        map_x, map_y = self.maps(view)
        return cv2.remap(image, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)

    # ------------------------------------------------------------------------------ points
    def to_rect(self, points: np.ndarray, view: str) -> np.ndarray:
        """Original (distorted) pixels (N, 2) of ``view`` -> rectified pixels (N, 2)."""
        pts = _as_points(points)
        if len(pts) == 0:
            return pts.copy()
        K, D, R, P = self._original(view)
        out = cv2.undistortPoints(pts.reshape(-1, 1, 2), K, D, R=R, P=P, criteria=_UNDISTORT_CRITERIA)
        return out.reshape(-1, 2).astype(np.float64)

    def to_original(self, points: np.ndarray, view: str) -> np.ndarray:
        """Rectified pixels (N, 2) of ``view`` -> original (distorted) pixels (N, 2).

        The rectified pixel's ray is rotated back into the original camera (``R^T``) and projected
        with the original intrinsics and distortion.
        """
        pts = _as_points(points)
        if len(pts) == 0:
            return pts.copy()
        K, D, R, P = self._original(view)
        homogeneous = np.column_stack([pts, np.ones(len(pts))])
        rays_rect = np.linalg.solve(P[:, :3], homogeneous.T)  # 3 x N, in the rectified camera
        rays = (R.T @ rays_rect).T
        out, _ = cv2.projectPoints(rays.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), K, D)
        return out.reshape(-1, 2).astype(np.float64)

    def rectified_to_left_camera(self, points_rect: np.ndarray) -> np.ndarray:
        """3D points (N, 3) in the rectified left frame -> the ORIGINAL left camera frame (of K1)."""
        X = np.asarray(points_rect, dtype=np.float64).reshape(-1, 3)
        return X @ self.R1  # (R1^T X^T)^T

    def left_camera_to_rectified(self, points: np.ndarray) -> np.ndarray:
        """3D points (N, 3) in the original left camera frame -> the rectified left frame."""
        X = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        return X @ self.R1.T


def _scaled_intrinsics(calib: Calibration, size: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """K1, K2 for images of ``size``, resized from the calibration's size."""
    w0, h0 = calib.image_size
    w, h = size
    if (w, h) == (w0, h0):
        return calib.K1.copy(), calib.K2.copy()
    sx, sy = w / w0, h / h0
    if abs(sx - sy) > 0.01 * max(sx, sy):
        raise UsageError(
            f"images are {w}x{h} but the calibration is for {w0}x{h0} (a different aspect ratio)"
        )
    # Pixel centres: x_new + 0.5 = s * (x_old + 0.5).
    scale = np.array([[sx, 0.0, 0.5 * sx - 0.5], [0.0, sy, 0.5 * sy - 0.5], [0.0, 0.0, 1.0]])
    return scale @ calib.K1, scale @ calib.K2


def _border_rays(K: np.ndarray, D: np.ndarray, R: np.ndarray, size: tuple[int, int], per_edge: int = 64):
    """The original image's border, edge by edge (top, bottom, left, right), as normalised
    coordinates in the rectified camera; points where the distortion does not invert (their
    round trip misses by more than half a pixel) are dropped."""
    w, h = size
    t = np.linspace(0.0, 1.0, per_edge)
    edges = {
        "top": np.column_stack([t * (w - 1), np.zeros_like(t)]),
        "bottom": np.column_stack([t * (w - 1), np.full_like(t, h - 1.0)]),
        "left": np.column_stack([np.zeros_like(t), t * (h - 1)]),
        "right": np.column_stack([np.full_like(t, w - 1.0), t * (h - 1)]),
    }
    out = {}
    for name, px in edges.items():
        rect = cv2.undistortPoints(px.reshape(-1, 1, 2), K, D, R=R, criteria=_UNDISTORT_CRITERIA).reshape(-1, 2)
        rays = np.column_stack([rect, np.ones(len(rect))]) @ R  # back into the original camera
        ok = rays[:, 2] > 0
        back = np.full_like(px, np.inf)
        if ok.any():
            proj, _ = cv2.projectPoints(rays[ok].reshape(-1, 1, 3), np.zeros(3), np.zeros(3), K, D)
            back[ok] = proj.reshape(-1, 2)
        good = np.all(np.isfinite(rect), axis=1) & (np.linalg.norm(back - px, axis=1) < 0.5)
        out[name] = rect[good]
    return out


def _rectified_camera(Ks, Ds, Rs, size: tuple[int, int], alpha: float):
    """The shared rectified camera matrix for free scaling ``alpha`` (cv2.stereoRectify's
    meaning), and each view's valid pixel rectangle (x, y, w, h).

    alpha = 1: the smallest zoom that keeps every original pixel of both views in the image;
    alpha = 0: the largest that shows only valid pixels of both; in between, linear (focal
    length and centre), as OpenCV does. Square pixels; one principal point for both views.
    """
    w, h = size
    outer, inner = [], []
    for K, D, R in zip(Ks, Ds, Rs):
        b = _border_rays(K, D, R, size)
        if any(len(b[e]) < 2 for e in b):
            raise UsageError("calibration: the lens distortion does not invert along the image border; check D1/D2")
        every = np.concatenate(list(b.values()))
        outer.append((every[:, 0].min(), every[:, 1].min(), every[:, 0].max(), every[:, 1].max()))
        inner.append((b["left"][:, 0].max(), b["top"][:, 1].max(), b["right"][:, 0].min(), b["bottom"][:, 1].min()))
    outer, inner = np.array(outer), np.array(inner)
    out_box = np.array([outer[:, 0].min(), outer[:, 1].min(), outer[:, 2].max(), outer[:, 3].max()])
    in_box = np.array([inner[:, 0].max(), inner[:, 1].max(), inner[:, 2].min(), inner[:, 3].min()])
    if not (in_box[2] > in_box[0] and in_box[3] > in_box[1]):
        in_box = out_box  # the views do not overlap in a rectangle: fall back to keeping all
    # Focal lengths (pixels per unit of normalised coordinate) that fit each box to the image.
    f_out = min((w - 1) / (out_box[2] - out_box[0]), (h - 1) / (out_box[3] - out_box[1]))
    f_in = max((w - 1) / (in_box[2] - in_box[0]), (h - 1) / (in_box[3] - in_box[1]))
    f = (1.0 - alpha) * f_in + alpha * f_out
    centre = (1.0 - alpha) * 0.5 * (in_box[:2] + in_box[2:]) + alpha * 0.5 * (out_box[:2] + out_box[2:])
    cx, cy = (w - 1) / 2.0 - f * centre[0], (h - 1) / 2.0 - f * centre[1]
    K_rect = np.array([[f, 0.0, cx], [0.0, f, cy], [0.0, 0.0, 1.0]])
    rois = []
    for box in inner:
        x0, y0 = np.floor(f * box[0] + cx), np.floor(f * box[1] + cy)
        x1, y1 = np.ceil(f * box[2] + cx), np.ceil(f * box[3] + cy)
        x0, y0, x1, y1 = max(x0, 0), max(y0, 0), min(x1, w), min(y1, h)
        rois.append((int(x0), int(y0), int(max(x1 - x0, 0)), int(max(y1 - y0, 0))))
    return K_rect, rois[0], rois[1]


def clear_cache() -> None:
    """Forget every cached rectification (for tests and long-running processes)."""
    with _cache_lock:
        _cache.clear()
