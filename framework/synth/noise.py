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
    up_rows = round(lattice_rows * cell)
    up_cols = round(lattice_cols * cell)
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
    (radians, from the column axis towards the row axis). Used for muscle fibres and fat.

    One bicubic warp of a small Gaussian lattice: output pixel ``p`` reads the lattice at
    ``(p . e_along / cell_along, p . e_across / cell_across)``.
    """
    rows, cols = shape
    cell_along, cell_across = max(float(cell_along), 1.0), max(float(cell_across), 1.0)
    c, s = np.cos(angle), np.sin(angle)
    along = np.array([c, s]) / cell_along
    across = np.array([-s, c]) / cell_across
    corners = np.array([[0, 0], [cols, 0], [0, rows], [cols, rows]], float)
    a, b = corners @ along, corners @ across
    lattice = rng.standard_normal((int(np.ceil(b.max() - b.min())) + 6, int(np.ceil(a.max() - a.min())) + 6)).astype(np.float32)
    M = np.array([[along[0], along[1], 2.5 - a.min()], [across[0], across[1], 2.5 - b.min()]])
    return cv2.warpAffine(lattice, M, (cols, rows), flags=cv2.INTER_CUBIC | cv2.WARP_INVERSE_MAP,
                          borderMode=cv2.BORDER_REFLECT)


def smoothstep(edge0: float, edge1: float, x: np.ndarray) -> np.ndarray:
    """Hermite step from 0 at ``edge0`` to 1 at ``edge1``."""
    t = np.clip((x - edge0) / (edge1 - edge0), 0.0, 1.0)
    return t * t * (3.0 - 2.0 * t)
