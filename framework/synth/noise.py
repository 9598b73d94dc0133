"""Procedural noise on regular grids (value noise, fractal sums, stretched and rotated noise).

Everything is drawn from the given ``numpy.random.Generator`` and interpolated with OpenCV's
bicubic resize, so it is fast (a few milliseconds per megasample) and deterministic.
"""
from __future__ import annotations

import cv2
import numpy as np


def value_noise(rng: np.random.Generator, shape: tuple[int, int], cell: float) -> np.ndarray:
    """(rows, cols) float32 smooth noise with features about ``cell`` samples wide (std ~0.8).

    A Gaussian random lattice one value per ``cell`` samples, interpolated bicubically, with a
    random sub-cell offset so lattice lines do not line up between layers.
    """
    rows, cols = shape
    cell = max(float(cell), 1.0)
    lattice_rows = int(np.ceil(rows / cell)) + 4
    lattice_cols = int(np.ceil(cols / cell)) + 4
    lattice = rng.standard_normal((lattice_rows, lattice_cols)).astype(np.float32)
    up_rows = int(round(lattice_rows * cell))
    up_cols = int(round(lattice_cols * cell))
    up = cv2.resize(lattice, (up_cols, up_rows), interpolation=cv2.INTER_CUBIC)
    r0 = int(rng.integers(int(cell), max(int(cell) + 1, up_rows - rows - int(cell) + 1)))
    c0 = int(rng.integers(int(cell), max(int(cell) + 1, up_cols - cols - int(cell) + 1)))
    return np.ascontiguousarray(up[r0: r0 + rows, c0: c0 + cols])


def fractal_noise(rng: np.random.Generator, shape: tuple[int, int], cell: float, octaves: int = 4,
                  gain: float = 0.5, finest_cell: float = 1.5) -> np.ndarray:
    """Sum of `value_noise` octaves (cell halves, amplitude times ``gain`` each octave)."""
    total = np.zeros(shape, np.float32)
    amplitude = 1.0
    norm = 0.0
    for _ in range(octaves):
        if cell < finest_cell:
            break
        total += np.float32(amplitude) * value_noise(rng, shape, cell)
        norm += amplitude * amplitude
        cell /= 2.0
        amplitude *= gain
    return total / np.float32(np.sqrt(max(norm, 1e-12)))


def stretched_noise(rng: np.random.Generator, shape: tuple[int, int], cell_along: float,
                    cell_across: float, angle: float) -> np.ndarray:
    """Anisotropic noise: streaks ``cell_along`` long and ``cell_across`` wide along ``angle``
    (radians, from the column axis towards the row axis). Used for muscle fibres and fat."""
    rows, cols = shape
    side = int(np.ceil(np.hypot(rows, cols))) + 4
    base_rows = max(2, int(np.ceil(side / max(cell_across, 1.0))) + 4)
    base_cols = max(2, int(np.ceil(side / max(cell_along, 1.0))) + 4)
    lattice = rng.standard_normal((base_rows, base_cols)).astype(np.float32)
    canvas = cv2.resize(lattice, (side, side), interpolation=cv2.INTER_CUBIC)
    centre = (side / 2.0, side / 2.0)
    M = cv2.getRotationMatrix2D(centre, -np.degrees(angle), 1.0)
    M[0, 2] += cols / 2.0 - centre[0]
    M[1, 2] += rows / 2.0 - centre[1]
    return cv2.warpAffine(canvas, M, (cols, rows), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)


def smoothstep(edge0: float, edge1: float, x: np.ndarray) -> np.ndarray:
    """Hermite step from 0 at ``edge0`` to 1 at ``edge1``."""
    t = np.clip((x - edge0) / (edge1 - edge0), 0.0, 1.0)
    return t * t * (3.0 - 2.0 * t)
