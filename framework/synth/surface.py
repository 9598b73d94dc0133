"""The tissue surface: a smooth analytic heightfield in the tissue frame, its sampled grid, and
per-pixel ray casting against it.

Tissue frame: ``u``, ``v`` span the table plane (mm), ``w`` is height towards the cameras. The
heightfield ``w = h(u, v)`` is a few long waves plus a gentle bowl or dome; the thread is draped on
the exact function, the renderer casts rays against a fine bilinear grid of it (the two differ by
a few micrometres).
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

RAY_ITERATIONS = 4


@dataclass(frozen=True)
class Heightfield:
    """``h(u, v) = sum_i a_i cos(k_i . (u, v) + phi_i) + (u, v) C (u, v)^T / 2`` (mm)."""

    wave_vectors: np.ndarray  # (M, 2) radians per mm
    amplitudes: np.ndarray  # (M,) mm
    phases: np.ndarray  # (M,)
    curvature: np.ndarray  # (2, 2) 1/mm

    def height(self, u: np.ndarray, v: np.ndarray) -> np.ndarray:
        u = np.asarray(u, np.float64)
        v = np.asarray(v, np.float64)
        h = 0.5 * (self.curvature[0, 0] * u * u + 2 * self.curvature[0, 1] * u * v + self.curvature[1, 1] * v * v)
        for (ku, kv), a, phi in zip(self.wave_vectors, self.amplitudes, self.phases):
            h = h + a * np.cos(ku * u + kv * v + phi)
        return h

    def gradient(self, u: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        u = np.asarray(u, np.float64)
        v = np.asarray(v, np.float64)
        du = self.curvature[0, 0] * u + self.curvature[0, 1] * v
        dv = self.curvature[0, 1] * u + self.curvature[1, 1] * v
        for (ku, kv), a, phi in zip(self.wave_vectors, self.amplitudes, self.phases):
            s = -a * np.sin(ku * u + kv * v + phi)
            du = du + s * ku
            dv = dv + s * kv
        return du, dv

    def normal(self, u: np.ndarray, v: np.ndarray) -> np.ndarray:
        """(N, 3) unit normals (towards +w)."""
        du, dv = self.gradient(u, v)
        n = np.stack([-du, -dv, np.ones_like(du)], axis=-1)
        return n / np.linalg.norm(n, axis=-1, keepdims=True)


def sample_heightfield(rng: np.random.Generator, relief_mm: float, wavelength_mm: float,
                       bowl_radius_mm: float, waves: int = 6) -> Heightfield:
    """A random heightfield: ``waves`` waves of 0.5-1.5 times ``wavelength_mm`` whose amplitudes
    sum to about ``relief_mm``, and a bowl or dome of radius about ``bowl_radius_mm``."""
    angles = rng.uniform(0.0, np.pi, size=waves)
    lengths = wavelength_mm * rng.uniform(0.5, 1.5, size=waves)
    k = (2 * np.pi / lengths)[:, None] * np.stack([np.cos(angles), np.sin(angles)], axis=1)
    weights = rng.uniform(0.3, 1.0, size=waves) * (lengths / wavelength_mm)
    amplitudes = relief_mm * weights / weights.sum()
    phases = rng.uniform(0.0, 2 * np.pi, size=waves)
    c = rng.choice([-1.0, 1.0]) / (bowl_radius_mm * rng.uniform(0.7, 1.5))
    aniso = rng.uniform(0.3, 1.0)
    theta = rng.uniform(0, np.pi)
    Q = np.array([[np.cos(theta), -np.sin(theta)], [np.sin(theta), np.cos(theta)]])
    curvature = Q @ np.diag([c, c * aniso]) @ Q.T
    return Heightfield(wave_vectors=k, amplitudes=amplitudes, phases=phases, curvature=curvature)


@dataclass(frozen=True)
class Grid:
    """A regular grid on the tissue plane: sample ``[row, col]`` sits at ``origin + spacing * (col, row)``."""

    origin: tuple[float, float]  # (u, v) of sample [0, 0], mm
    spacing: float  # mm
    shape: tuple[int, int]  # (rows, cols)

    def coordinates(self, u: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Fractional (col, row) of tissue-plane points, float32 (for ``cv2.remap``)."""
        inv = np.float32(1.0 / self.spacing)
        return ((u - np.float32(self.origin[0])) * inv).astype(np.float32, copy=False), \
               ((v - np.float32(self.origin[1])) * inv).astype(np.float32, copy=False)

    def mesh(self) -> tuple[np.ndarray, np.ndarray]:
        rows, cols = self.shape
        u = self.origin[0] + self.spacing * np.arange(cols)
        v = self.origin[1] + self.spacing * np.arange(rows)
        return np.meshgrid(u, v)


def grid_over(bounds: tuple[float, float, float, float], spacing: float, max_side: int) -> Grid:
    """A grid covering ``(u_min, v_min, u_max, v_max)`` at ``spacing`` (coarsened to ``max_side``)."""
    u0, v0, u1, v1 = bounds
    spacing = max(spacing, (u1 - u0) / (max_side - 1), (v1 - v0) / (max_side - 1))
    cols = int(np.ceil((u1 - u0) / spacing)) + 1
    rows = int(np.ceil((v1 - v0) / spacing)) + 1
    return Grid(origin=(u0, v0), spacing=spacing, shape=(rows, cols))


def sample(grid: Grid, images: list[np.ndarray], u: np.ndarray, v: np.ndarray,
           interpolation: int = cv2.INTER_LINEAR) -> list[np.ndarray]:
    """Bilinear lookups of grid images at tissue-plane points (arrays of one shape)."""
    cols, rows = grid.coordinates(u, v)
    return [cv2.remap(image, cols, rows, interpolation, borderMode=cv2.BORDER_REPLICATE) for image in images]


def cast_rays(grid: Grid, heights: np.ndarray, slope_u: np.ndarray, slope_v: np.ndarray, origin: np.ndarray,
              du: np.ndarray, dv: np.ndarray, dw: np.ndarray, iterations: int = RAY_ITERATIONS):
    """Where the rays ``origin + t (du, dv, dw)`` meet the surface ``w = heights(u, v)``.

    Newton's method on ``f(t) = origin_w + t dw - h(u(t), v(t))`` from the plane at the mean
    height (``heights`` and its slopes are grids). Returns float32 ``u``, ``v``, ``w`` and the
    surface slopes there.
    """
    f32 = np.float32
    ou, ov, ow = (f32(c) for c in origin)
    t = (f32(heights.mean()) - ow) / dw
    for _ in range(iterations):
        u = ou + t * du
        v = ov + t * dv
        h, hu, hv = sample(grid, [heights, slope_u, slope_v], u, v)
        residual = ow + t * dw - h
        slope = dw - hu * du - hv * dv
        np.copysign(np.maximum(np.abs(slope), f32(1e-6)), slope, out=slope)
        t -= residual / slope
    u = ou + t * du
    v = ov + t * dv
    return u, v, ow + t * dw, hu, hv
