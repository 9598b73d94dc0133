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
    """A regular grid on the tissue plane, turned by ``angle``: sample ``[row, col]`` sits at
    ``origin + spacing * (col * e_col + row * e_row)`` with ``e_col = (cos a, sin a)`` and
    ``e_row = (-sin a, cos a)``. (The renderer turns it to the camera's image axes, so a
    rectangle of texels covers what the camera sees with little waste.)"""

    origin: tuple[float, float]  # (u, v) of sample [0, 0], mm
    spacing: float  # mm
    shape: tuple[int, int]  # (rows, cols)
    angle: float = 0.0

    def to_local(self, uv: np.ndarray) -> np.ndarray:
        """(N, 2) tissue-plane points as fractional (col, row)."""
        c, s = np.cos(self.angle), np.sin(self.angle)
        d = np.asarray(uv, np.float64) - np.asarray(self.origin)
        return np.stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]], axis=1) / self.spacing

    def coordinates(self, u: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Fractional (col, row) of tissue-plane points, float32 (for ``cv2.remap``)."""
        f32 = np.float32
        c, s = np.cos(self.angle) / self.spacing, np.sin(self.angle) / self.spacing
        u0, v0 = self.origin
        col = u * f32(c)
        col += v * f32(s)
        col -= f32(c * u0 + s * v0)
        row = v * f32(c)
        row -= u * f32(s)
        row -= f32(-s * u0 + c * v0)
        return col, row

    def mesh(self) -> tuple[np.ndarray, np.ndarray]:
        """Tissue-plane (u, v) of every sample, (rows, cols) float64 each."""
        rows, cols = self.shape
        col, row = np.meshgrid(np.arange(cols) * self.spacing, np.arange(rows) * self.spacing)
        c, s = np.cos(self.angle), np.sin(self.angle)
        return self.origin[0] + c * col - s * row, self.origin[1] + s * col + c * row


def grid_over(points_uv: np.ndarray, angle: float, spacing: float, max_side: int, margin: float = 0.0) -> Grid:
    """The smallest grid at ``angle`` covering ``points_uv`` (N, 2) plus ``margin`` mm, at
    ``spacing`` (coarsened so neither side exceeds ``max_side`` samples)."""
    c, s = np.cos(angle), np.sin(angle)
    local = np.stack([c * points_uv[:, 0] + s * points_uv[:, 1], -s * points_uv[:, 0] + c * points_uv[:, 1]], axis=1)
    lo = local.min(axis=0) - margin
    hi = local.max(axis=0) + margin
    spacing = max(spacing, *((hi - lo) / (max_side - 1)))
    cols, rows = (int(np.ceil(x)) + 1 for x in (hi - lo) / spacing)
    origin = (c * lo[0] - s * lo[1], s * lo[0] + c * lo[1])
    return Grid(origin=origin, spacing=float(spacing), shape=(rows, cols), angle=float(angle))


def sample(grid: Grid, images: list[np.ndarray], u: np.ndarray, v: np.ndarray,
           interpolation: int = cv2.INTER_LINEAR) -> list[np.ndarray]:
    """Bilinear lookups of grid images at tissue-plane points (arrays of one shape)."""
    cols, rows = grid.coordinates(u, v)
    return [cv2.remap(image, cols, rows, interpolation, borderMode=cv2.BORDER_REPLICATE) for image in images]


def _newton(grid: Grid, heights, slope_u, slope_v, origin, du, dv, dw, t, iterations: int):
    f32 = np.float32
    ou, ov, ow = (f32(c) for c in origin)
    for _ in range(iterations):
        u = ou + t * du
        v = ov + t * dv
        h, hu, hv = sample(grid, [heights, slope_u, slope_v], u, v)
        residual = ow + t * dw - h
        slope = dw - hu * du - hv * dv
        np.copysign(np.maximum(np.abs(slope), f32(1e-6)), slope, out=slope)
        t = t - residual / slope
    return t, hu, hv


def cast_rays(grid: Grid, heights: np.ndarray, slope_u: np.ndarray, slope_v: np.ndarray, origin: np.ndarray,
              du: np.ndarray, dv: np.ndarray, dw: np.ndarray, iterations: int = RAY_ITERATIONS):
    """Where the rays ``origin + t (du, dv, dw)`` meet the surface ``w = heights(u, v)``.

    Newton's method on ``f(t) = origin_w + t dw - h(u(t), v(t))`` (``heights`` and its slopes
    are grids): from the plane at the mean height on every 4th ray, the smooth ``t`` is then
    interpolated to all rays and polished by one more step each. Returns float32 ``u``, ``v``,
    ``w`` and the surface slopes there.
    """
    f32 = np.float32
    step = 4
    rows, cols = du.shape
    coarse = (slice(None, None, step), slice(None, None, step))
    d_coarse = [np.ascontiguousarray(x[coarse]) for x in (du, dv, dw)]
    t0 = (f32(heights.mean()) - f32(origin[2])) / d_coarse[2]
    t_coarse, _, _ = _newton(grid, heights, slope_u, slope_v, origin, *d_coarse, t0, iterations)
    # coarse sample i sits at pixel step * i; cv2.resize puts it at step * i + (step - 1) / 2
    t = cv2.resize(t_coarse, (t_coarse.shape[1] * step, t_coarse.shape[0] * step), interpolation=cv2.INTER_LINEAR)
    shift = (step - 1) // 2
    t = np.ascontiguousarray(np.pad(t, ((0, shift), (0, shift)), mode="edge")[shift: shift + rows, shift: shift + cols])
    t, hu, hv = _newton(grid, heights, slope_u, slope_v, origin, du, dv, dw, t, 1)
    ou, ov, ow = (f32(c) for c in origin)
    return ou + t * du, ov + t * dv, ow + t * dw, hu, hv
