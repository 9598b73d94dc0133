"""The data types that flow between stages.

Every stage input and output is declared with one of these tokens. The pipeline validator checks
that a wired output's type equals the input's type; the runner checks each produced value with
`check` and logs it to Rerun by its type (see `suturekit.framework.logging`).

Coordinates are pixels (x right, y down, (0, 0) the centre of the top-left pixel). Per-view stages
work in RECTIFIED pixels; the runner maps what `result.json` needs back to original pixels.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class DataType:
    """A named kind of value with a shape check."""

    name: str
    doc: str

    def check(self, value: object) -> str | None:
        """Return None if ``value`` is of this type, else a short reason."""
        return _CHECKS[self.name](value)

    def __str__(self) -> str:
        return self.name


def _array(value: object, ndim: tuple[int, ...], last: int | None = None, dtype_kinds: str = "fiub") -> str | None:
    if not isinstance(value, np.ndarray):
        return f"expected a numpy array, got {type(value).__name__}"
    if value.ndim not in ndim:
        return f"expected {' or '.join(map(str, ndim))} dimensions, got {value.ndim}"
    if last is not None and value.shape[-1] != last:
        return f"expected last axis of length {last}, got shape {value.shape}"
    if value.dtype.kind not in dtype_kinds:
        return f"unexpected dtype {value.dtype}"
    return None


def _check_image(v: object) -> str | None:
    r = _array(v, (2, 3), dtype_kinds="uf")
    if r is None and v.ndim == 3 and v.shape[2] not in (1, 3, 4):  # type: ignore[union-attr]
        return f"expected 1, 3 or 4 channels, got shape {v.shape}"  # type: ignore[union-attr]
    return r


def _check_point(v: object) -> str | None:
    if not isinstance(v, np.ndarray) or v.shape != (2,) or v.dtype.kind != "f":
        return "expected a float array of shape (2,)"
    return None


_CHECKS = {
    "image": _check_image,
    "field": lambda v: _array(v, (2,), dtype_kinds="f"),
    "mask": lambda v: None if isinstance(v, np.ndarray) and v.ndim == 2 and v.dtype == bool else "expected a 2-D bool array",
    "point2": _check_point,
    "points2": lambda v: _array(v, (2,), last=2, dtype_kinds="f"),
    "scored_points2": lambda v: _array(v, (2,), last=3, dtype_kinds="f"),
    "points3": lambda v: _array(v, (2,), last=3, dtype_kinds="f"),
    "scalar": lambda v: None if isinstance(v, (int, float, np.floating, np.integer)) else "expected a number",
}

IMAGE = DataType("image", "an image, HxW or HxWxC, uint8/uint16/float (rectified for per-view stages)")
FIELD = DataType("field", "a float HxW map (response, scale, potential, arrival time)")
MASK = DataType("mask", "a bool HxW map")
POINT2 = DataType("point2", "one pixel position (x, y), float64")
POINTS2 = DataType("points2", "an ordered (N, 2) polyline of pixel positions (x, y), float64")
SCORED_POINTS2 = DataType("scored_points2", "(N, 3) candidates (x, y, confidence), float64")
POINTS3 = DataType("points3", "(N, 3) points in millimetres, float64")
SCALAR = DataType("scalar", "a number")

ALL_TYPES = {t.name: t for t in (IMAGE, FIELD, MASK, POINT2, POINTS2, SCORED_POINTS2, POINTS3, SCALAR)}
