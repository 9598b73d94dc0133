"""Reading the inputs with clear errors, writing results atomically."""
from __future__ import annotations

import json
import math
import os
import tempfile
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from .calibration import Calibration, load_calibration
from .errors import UsageError

MAX_PIXELS = 50_000_000


def load_image(path: str | os.PathLike, role: str = "image") -> np.ndarray:
    """Read an image OpenCV understands (8- or 16-bit, grey or colour), as it is stored."""
    path = str(path)
    if not os.path.isfile(path):
        raise UsageError(f"{path}: {role} image not found")
    if os.path.getsize(path) == 0:
        raise UsageError(f"{path}: {role} image is an empty file")
    try:
        data = np.fromfile(path, dtype=np.uint8)
    except OSError as exc:
        raise UsageError(f"{path}: cannot read {role} image ({exc.strerror})") from None
    image = cv2.imdecode(data, cv2.IMREAD_UNCHANGED) if data.size else None
    if image is None:
        raise UsageError(f"{path}: {role} image is not an image OpenCV can read")
    if image.size == 0 or min(image.shape[:2]) == 0:
        raise UsageError(f"{path}: {role} image is empty")
    if image.shape[0] * image.shape[1] > MAX_PIXELS:
        raise UsageError(
            f"{path}: {role} image has {image.shape[1]}x{image.shape[0]} pixels, more than {MAX_PIXELS // 1_000_000} megapixels"
        )
    if image.dtype not in (np.uint8, np.uint16):
        raise UsageError(f"{path}: {role} image must be 8- or 16-bit (got {image.dtype})")
    if image.ndim == 3 and image.shape[2] == 4:
        image = cv2.cvtColor(image, cv2.COLOR_BGRA2BGR)
    return image


def load_stereo(left: str | os.PathLike, right: str | os.PathLike, calib: str | os.PathLike) -> tuple[np.ndarray, np.ndarray, Calibration]:
    """Both images and the calibration, checked against each other."""
    calibration = load_calibration(calib)
    left_img = load_image(left, "left")
    right_img = load_image(right, "right")
    if left_img.shape[:2] != right_img.shape[:2]:
        raise UsageError(
            f"{right}: right image is {right_img.shape[1]}x{right_img.shape[0]} but the left image {left} is {left_img.shape[1]}x{left_img.shape[0]}"
        )
    width, height = calibration.image_size
    if (left_img.shape[1], left_img.shape[0]) != (width, height):
        raise UsageError(
            f"{left}: image is {left_img.shape[1]}x{left_img.shape[0]} but the calibration {calib} was made at {width}x{height}"
        )
    return left_img, right_img, calibration


def write_json_atomic(path: str | os.PathLike, data: Any) -> None:
    """Write JSON to a temp file beside ``path`` and rename it: readers never see half a file."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            json.dump(_finite(data), fh, indent=2, default=_json_default, allow_nan=False)
            fh.write("\n")
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def _finite(obj: Any) -> Any:
    """NaN and infinities become null: strict JSON that every reader accepts."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _finite(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_finite(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _finite(obj.tolist())
    if isinstance(obj, np.floating):
        return _finite(float(obj))
    return obj


def json_data(obj: Any) -> Any:
    """``obj`` as it reads back from the JSON this module writes (NaN -> None, arrays -> lists)."""
    return json.loads(json.dumps(_finite(obj), default=_json_default, allow_nan=False))


def _json_default(obj: Any) -> Any:
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, (np.floating, np.integer)):
        return obj.item()
    raise TypeError(f"not JSON-serialisable: {type(obj).__name__}")


def read_json(path: str | os.PathLike, what: str = "file") -> dict[str, Any]:
    try:
        with open(path, encoding="utf-8") as fh:
            return json.load(fh)
    except FileNotFoundError:
        raise UsageError(f"{path}: {what} not found") from None
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise UsageError(f"{path}: {what} is not valid JSON ({exc})") from None
