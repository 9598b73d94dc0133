"""The suture thread's centreline: a smooth planar curve that never comes near itself, draped
on the tissue heightfield with a few raised stretches, cut to an exact 3D arc length.

The curve starts at the free end (the tip, arc length 0) and ends where it enters the tissue:
over its last few millimetres the centre sinks to the surface, and a short extension beyond
that point (not part of the truth) carries on under the surface so the renderer can show the
tube disappearing into the tissue.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..reconstruct import polyline_length
from .surface import Heightfield

DENSE_STEP_MM = 0.1  # spacing of the dense centreline the renderer resamples
TRUTH_STEP_MM = 0.25  # spacing of truth.json's points_mm
_MAX_ATTEMPTS = 200


@dataclass(frozen=True)
class ThreadPath:
    """A thread in the tissue frame (mm). ``truth_points`` is the exact-length centreline (tip
    first); ``dense_points``/``dense_elevation`` the same curve densely sampled plus the part
    under the tissue, with the centre's height above the surface (negative: below)."""

    truth_points: np.ndarray  # (N, 3)
    dense_points: np.ndarray  # (M, 3)
    dense_elevation: np.ndarray  # (M,) mm, centre height above the surface along w
    dense_arc: np.ndarray  # (M,) arc length from the tip, mm (beyond ``length`` under the tissue)
    length: float
    radius: float




def _cumulative_arc(points: np.ndarray) -> np.ndarray:
    return np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(points, axis=0), axis=1))])


def resample_by_arc_length(points: np.ndarray, count: int) -> np.ndarray:
    """``count`` points evenly spaced along the polyline (by arc length), ends kept."""
    arc = _cumulative_arc(points)
    targets = np.linspace(0.0, arc[-1], count)
    return np.stack([np.interp(targets, arc, points[:, k]) for k in range(points.shape[1])], axis=1)


def _min_separation(xy: np.ndarray, arc: np.ndarray, min_arc_gap: float) -> float:
    """Smallest distance between two points of the curve at least ``min_arc_gap`` apart along it."""
    step = max(1, round(0.5 / max(arc[1] - arc[0], 1e-9)))
    pts, s = xy[::step], arc[::step]
    d = np.linalg.norm(pts[:, None, :] - pts[None, :, :], axis=-1)
    far = np.abs(s[:, None] - s[None, :]) >= min_arc_gap
    return float(d[far].min()) if far.any() else np.inf


def planar_curve(rng: np.random.Generator, length: float, clearance: float, min_radius: float = 4.0) -> np.ndarray:
    """(N, 2) points of a smooth curve of arc length ``length`` (mm, step `DENSE_STEP_MM`), centred
    on its bounding box, whose parts more than ``2.5 * clearance`` apart along it stay more than
    ``clearance`` apart, with curvature radius at least ``min_radius``.

    The curvature is a random sum of 1-4 slow sinusoids and a bias, scaled to a random total
    turning of 0.3-2 turns of a half circle (arcs, S-curves, hooks, semi-hearts, open loops).
    """
    count = round(length / DENSE_STEP_MM) + 1
    s = np.linspace(0.0, length, count)
    ds = s[1] - s[0]
    for _ in range(_MAX_ATTEMPTS):
        modes = int(rng.integers(1, 5))
        kappa = np.full(count, rng.normal(0.0, 1.0))
        for _ in range(modes):
            freq = rng.uniform(0.3, 2.5)
            kappa += rng.normal(0.0, 1.0) * np.sin(2 * np.pi * freq * s / length + rng.uniform(0, 2 * np.pi))
        turning = np.trapezoid(np.abs(kappa), s)
        if turning < 1e-9:
            continue
        kappa *= rng.uniform(0.3, 2.0) * np.pi / turning
        peak = np.abs(kappa).max()
        if peak > 1.0 / min_radius:
            kappa *= (1.0 / min_radius) / peak
        theta = rng.uniform(0, 2 * np.pi) + np.concatenate([[0.0], np.cumsum(0.5 * (kappa[1:] + kappa[:-1]) * ds)])
        step = np.stack([np.cos(theta), np.sin(theta)], axis=1)
        xy = np.concatenate([[[0.0, 0.0]], np.cumsum(0.5 * (step[1:] + step[:-1]) * ds, axis=0)])
        if _min_separation(xy, s, 2.5 * clearance) <= clearance:
            continue
        centre = 0.5 * (xy.min(axis=0) + xy.max(axis=0))
        return xy - centre
    raise RuntimeError("could not draw a thread curve that keeps clear of itself")


def lift_profile(rng: np.random.Generator, length: float) -> list[tuple[float, float, float]]:
    """Raised stretches as (centre arc mm, half width mm, height mm): 0-2 in the body, and the
    free end often curls up a little (half width measured from the tip)."""
    bumps = []
    for _ in range(int(rng.choice([0, 1, 1, 2]))):
        bumps.append((rng.uniform(0.15, 0.75) * length, rng.uniform(3.0, 9.0), rng.uniform(0.5, 2.5)))
    if rng.random() < 0.4:
        bumps.append((0.0, rng.uniform(3.0, 8.0), rng.uniform(0.3, 1.5)))
    return bumps


def _elevation(arc: np.ndarray, entry: float, radius: float, bumps, entry_ramp: float) -> np.ndarray:
    """Centre height above the surface along the plane arc: resting (radius) plus bumps, easing
    to 0 at ``entry`` (the entry point), and below the surface beyond it."""
    e = np.full(arc.shape, radius)
    for centre, half_width, height in bumps:
        x = np.clip(np.abs(arc - centre) / half_width, 0.0, 1.0)
        e += height * np.cos(0.5 * np.pi * x) ** 2
    to_end = entry - arc
    ramp = np.clip(to_end / entry_ramp, 0.0, 1.0)
    ease = ramp * ramp * (3 - 2 * ramp)
    return np.where(to_end >= 0, e * ease, -radius * np.clip(-to_end / (1.5 * radius), 0.0, 1.5))


def drape(curve_uv: np.ndarray, heightfield: Heightfield, elevation: np.ndarray) -> np.ndarray:
    """(N, 3) tissue-frame points above ``curve_uv`` at ``elevation`` along the surface normal's
    vertical component (so the perpendicular distance to the surface is about ``elevation``)."""
    u, v = curve_uv[:, 0], curve_uv[:, 1]
    du, dv = heightfield.gradient(u, v)
    w = heightfield.height(u, v) + elevation * np.sqrt(1.0 + du * du + dv * dv)
    return np.stack([u, v, w], axis=1)


def make_thread(rng: np.random.Generator, heightfield: Heightfield, length: float, diameter: float,
                clearance: float) -> ThreadPath:
    """Draw a curve, drape it, and place the entry point along it so that the centreline's 3D
    arc length (of the `TRUTH_STEP_MM` polyline written to truth.json) equals ``length``."""
    radius = 0.5 * diameter
    # the plane curve runs on past the entry point (under the tissue)
    extra = 4.0 * radius + 1.0
    curve = planar_curve(rng, length + extra, clearance)
    bumps = lift_profile(rng, length)
    entry_ramp = float(rng.uniform(2.0, 4.0))
    plane_arc = _cumulative_arc(curve)
    truth_count = round(length / TRUTH_STEP_MM) + 1

    def build(entry: float):
        e = _elevation(plane_arc, entry, radius, bumps, entry_ramp)
        pts3 = drape(curve, heightfield, e)
        k = int(np.searchsorted(plane_arc, entry, side="right"))
        a = (entry - plane_arc[k - 1]) / (plane_arc[k] - plane_arc[k - 1])
        # the entry point itself: on the plane curve at ``entry``, centre on the surface
        end_uv = curve[k - 1] + a * (curve[k] - curve[k - 1])
        end_point = drape(end_uv[None], heightfield, np.zeros(1))
        dense_truth = np.vstack([pts3[:k], end_point]) if a > 0 else np.vstack([pts3[: k - 1], end_point])
        return resample_by_arc_length(dense_truth, truth_count), pts3, e

    # the 3D length grows with the entry's plane arc (slightly faster): a few secant steps
    entry = length * 0.98
    points, pts3, e = build(entry)
    current = polyline_length(points)
    previous = None
    for _ in range(40):
        if abs(current - length) <= 1e-10 * length:
            break
        if previous is None or abs(current - previous[1]) < 1e-15:
            step = (length - current) * entry / current
        else:
            step = (length - current) * (entry - previous[0]) / (current - previous[1])
        previous = (entry, current)
        entry = float(np.clip(entry + step, 0.5 * length, plane_arc[-1] - extra + 1.0))
        points, pts3, e = build(entry)
        current = polyline_length(points)
    return ThreadPath(truth_points=points, dense_points=pts3, dense_elevation=e, dense_arc=_cumulative_arc(pts3),
                      length=float(length), radius=float(radius))
