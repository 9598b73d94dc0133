"""Reference solutions for the fast-marching tests: scikit-fmm and closed forms."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
import skfmm


def skfmm_point_source(speed: np.ndarray, source: tuple[int, int], order: int) -> np.ndarray:
    """scikit-fmm's travel time from one pixel (x, y).

    phi = 1 everywhere and -1e-9 at the source puts the zero level set 1e-9 from the source
    pixel, so the source gets ~0 and its 4 neighbours ~1 / speed, as in Algorithm 1 (phi = 0
    at the source trips a scikit-fmm bug next to it with order=2; phi = -1 there would shift
    every time by about half a pixel).
    """
    phi = np.ones(speed.shape)
    phi[source[1], source[0]] = -1e-9
    return np.abs(np.asarray(skfmm.travel_time(phi, speed, dx=1.0, order=order)))


def grid(shape: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    y, x = np.mgrid[0 : shape[0], 0 : shape[1]]
    return x.astype(np.float64), y.astype(np.float64)


def euclidean_time(shape: tuple[int, int], source: tuple[int, int]) -> np.ndarray:
    x, y = grid(shape)
    return np.hypot(x - source[0], y - source[1])


def gradient_speed(shape: tuple[int, int], k: float) -> np.ndarray:
    x, _ = grid(shape)
    return 1.0 + k * x


def gradient_time(shape: tuple[int, int], source: tuple[int, int], k: float) -> np.ndarray:
    """Exact travel time for speed F = 1 + k x from a point source, in the unbounded plane.

    With u = x + 1/k the metric ds / F = ds / (k u) is the hyperbolic half-plane's scaled by 1/k,
    whose distance is arccosh(1 + r^2 / (2 u_p u_q)); so T = arccosh(1 + k^2 r^2 / (2 F_s F_p)) / k.
    """
    x, y = grid(shape)
    speed = 1.0 + k * x
    speed_source = 1.0 + k * source[0]
    r2 = (x - source[0]) ** 2 + (y - source[1]) ** 2
    return np.arccosh(1.0 + k * k * r2 / (2.0 * speed_source * speed)) / k


def gradient_geodesic_inside(
    shape: tuple[int, int], source: tuple[int, int], k: float
) -> np.ndarray:
    """Pixels whose unbounded-plane geodesic from the source stays inside the image.

    Geodesics bulge towards the fast side (+x): they are arcs of circles centred on the line
    u = x + 1/k = 0 (or horizontal segments). Where the arc leaves the image the bounded problem's
    answer is not the closed form, for any solver, so errors are only measured elsewhere.
    """
    width = shape[1]
    x, y = grid(shape)
    u_p, u_s = x + 1.0 / k, source[0] + 1.0 / k
    dy = y - source[1]
    with np.errstate(divide="ignore", invalid="ignore"):
        centre = ((u_p**2 + y**2) - (u_s**2 + source[1] ** 2)) / (2.0 * dy)
        radius = np.sqrt(u_s**2 + (source[1] - centre) ** 2)
    low, high = np.minimum(y, source[1]), np.maximum(y, source[1])
    apex_on_arc = (dy != 0) & (centre > low) & (centre < high)
    max_u = np.where(apex_on_arc, radius, np.maximum(u_p, u_s))
    return max_u - 1.0 / k <= width - 1 + 1e-9


@pytest.fixture
def ref() -> SimpleNamespace:
    return SimpleNamespace(
        skfmm_point_source=skfmm_point_source,
        euclidean_time=euclidean_time,
        gradient_speed=gradient_speed,
        gradient_time=gradient_time,
        gradient_geodesic_inside=gradient_geodesic_inside,
    )
