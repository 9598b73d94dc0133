"""The stereo calibration file of the contract: read, validate, write.

Nodes (``cv2.FileStorage``; ``.yml``, ``.yaml``, ``.json``, ``.xml``): ``image_width``,
``image_height``, ``K1``, ``K2`` (3x3), ``D1``, ``D2`` (1xN, N in {4, 5, 8, 12, 14}), ``R`` (3x3),
``T`` (3x1, millimetres) with ``X_right = R @ X_left + T``.
"""
from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from .errors import UsageError

_DIST_LENGTHS = (4, 5, 8, 12, 14)
_SUFFIXES = (".yml", ".yaml", ".json", ".xml")


@dataclass(frozen=True)
class Calibration:
    """A calibrated stereo rig. Arrays are float64; ``T`` is in millimetres."""

    image_size: tuple[int, int]  # (width, height)
    K1: np.ndarray
    D1: np.ndarray
    K2: np.ndarray
    D2: np.ndarray
    R: np.ndarray
    T: np.ndarray

    @property
    def baseline_mm(self) -> float:
        return float(np.linalg.norm(self.T))

    def key(self) -> bytes:
        """Bytes that identify this calibration (for caching rectification maps)."""
        parts = [np.asarray(self.image_size, np.float64)] + [
            np.ascontiguousarray(a, np.float64) for a in (self.K1, self.D1, self.K2, self.D2, self.R, self.T)
        ]
        return b"".join(p.tobytes() for p in parts)


def _read_matrix(fs: cv2.FileStorage, name: str, path: str) -> np.ndarray:
    node = fs.getNode(name)
    if node.empty() or node.isNone():
        raise UsageError(f"{path}: calibration node '{name}' is missing")
    mat = node.mat()
    if mat is None:
        raise UsageError(f"{path}: calibration node '{name}' is not a matrix")
    mat = np.asarray(mat, dtype=np.float64)
    if not np.all(np.isfinite(mat)):
        raise UsageError(f"{path}: calibration node '{name}' has values that are not finite")
    return mat


def _read_int(fs: cv2.FileStorage, name: str, path: str) -> int:
    node = fs.getNode(name)
    if node.empty() or node.isNone():
        raise UsageError(f"{path}: calibration node '{name}' is missing")
    value = node.real()
    if not np.isfinite(value) or value <= 0 or value != int(value):
        raise UsageError(f"{path}: calibration node '{name}' must be a positive integer (got {value})")
    return int(value)


def load_calibration(path: str | os.PathLike) -> Calibration:
    """Read and validate a calibration file; every problem is a one-line `UsageError`."""
    path = str(path)
    if not os.path.isfile(path):
        raise UsageError(f"{path}: calibration file not found")
    if not path.lower().endswith(_SUFFIXES):
        raise UsageError(f"{path}: calibration must be one of {', '.join(_SUFFIXES)}")
    try:
        fs = cv2.FileStorage(path, cv2.FILE_STORAGE_READ)
        opened = fs.isOpened()
    except (cv2.error, SystemError) as exc:  # OpenCV's parser errors surface as either
        detail = str(exc.__cause__ or exc).strip().splitlines()
        raise UsageError(f"{path}: not a readable calibration file ({detail[-1] if detail else 'parse error'})") from None
    if not opened:
        raise UsageError(f"{path}: not a readable calibration file")
    try:
        width = _read_int(fs, "image_width", path)
        height = _read_int(fs, "image_height", path)
        mats = {n: _read_matrix(fs, n, path) for n in ("K1", "D1", "K2", "D2", "R", "T")}
    finally:
        fs.release()
    for n in ("K1", "K2", "R"):
        if mats[n].shape != (3, 3):
            raise UsageError(f"{path}: calibration node '{n}' must be 3x3 (got {'x'.join(map(str, mats[n].shape))})")
    for n in ("D1", "D2"):
        if mats[n].size not in _DIST_LENGTHS or min(mats[n].shape) != 1:
            raise UsageError(f"{path}: calibration node '{n}' must be 1xN with N in {_DIST_LENGTHS} (got {'x'.join(map(str, mats[n].shape))})")
        mats[n] = mats[n].reshape(1, -1)
    if mats["T"].size != 3:
        raise UsageError(f"{path}: calibration node 'T' must be 3x1 (got {'x'.join(map(str, mats['T'].shape))})")
    mats["T"] = mats["T"].reshape(3, 1)
    for n in ("K1", "K2"):
        K = mats[n]
        if K[0, 0] <= 0 or K[1, 1] <= 0 or abs(K[2, 2] - 1.0) > 1e-9:
            raise UsageError(f"{path}: calibration node '{n}' is not a camera matrix (fx, fy > 0, K[2,2] = 1)")
    R = mats["R"]
    if not np.allclose(R @ R.T, np.eye(3), atol=1e-4) or np.linalg.det(R) <= 0:
        raise UsageError(f"{path}: calibration node 'R' is not a rotation matrix")
    if np.linalg.norm(mats["T"]) < 1e-9:
        raise UsageError(f"{path}: calibration node 'T' is zero: the cameras have no baseline")
    return Calibration(image_size=(width, height), **mats)


def save_calibration(calib: Calibration, path: str | os.PathLike) -> None:
    """Write ``calib`` in the contract's form, atomically (a temp file then a rename)."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in _SUFFIXES:
        raise UsageError(f"{path}: calibration must be one of {', '.join(_SUFFIXES)}")
    tmp = path.with_name(f".{path.stem}.tmp{os.getpid()}{suffix}")
    fs = cv2.FileStorage(str(tmp), cv2.FILE_STORAGE_WRITE)
    try:
        fs.write("image_width", int(calib.image_size[0]))
        fs.write("image_height", int(calib.image_size[1]))
        for n in ("K1", "D1", "K2", "D2", "R", "T"):
            fs.write(n, np.asarray(getattr(calib, n), np.float64))
    finally:
        fs.release()
    os.replace(tmp, path)
