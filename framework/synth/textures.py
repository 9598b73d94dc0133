"""Surface materials painted on the tissue plane (so both cameras see the same surface).

A material is an albedo map (linear BGR), a specular strength map, a bump map (mm, for shading
only) and a shininess, all on one `Grid` of the tissue frame. Each background of the paper's
experiments has a recipe: plain light and dark boards, a light board littered with distractors,
an artificial skin pad, and porcine meat with fat, vessels and wet highlights.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from .noise import fractal_noise, smoothstep, stretched_noise, value_noise
from .surface import Grid

_SHIFT = 4  # sub-texel precision of cv2 drawing (1/16 texel)


def srgb_to_linear(rgb: tuple[float, float, float]) -> np.ndarray:
    """An sRGB colour (0-255, R G B order) as linear BGR float32."""
    c = np.asarray(rgb, np.float64)[::-1] / 255.0
    lin = np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)
    return lin.astype(np.float32)


@dataclass(frozen=True)
class Material:
    albedo: np.ndarray  # (rows, cols, 3) float32 linear BGR
    specular: np.ndarray  # (rows, cols) float32
    bump: np.ndarray  # (rows, cols) float32 mm
    shininess: float

    def bump_slopes(self, spacing: float) -> tuple[np.ndarray, np.ndarray]:
        """The bump map's (d/du, d/dv) slopes, float32."""
        scale = 1.0 / (8.0 * spacing)
        du = cv2.Sobel(self.bump, cv2.CV_32F, 1, 0, ksize=3, scale=scale, borderType=cv2.BORDER_REPLICATE)
        dv = cv2.Sobel(self.bump, cv2.CV_32F, 0, 1, ksize=3, scale=scale, borderType=cv2.BORDER_REPLICATE)
        return du, dv


# ---------------------------------------------------------------- drawing helpers


def _pts(points_tex: np.ndarray) -> np.ndarray:
    return np.round(np.asarray(points_tex) * (1 << _SHIFT)).astype(np.int32).reshape(-1, 1, 2)


def _blend(albedo: np.ndarray, mask: np.ndarray, colour: np.ndarray, opacity: float = 1.0) -> None:
    """In place: ``albedo = albedo (1 - a) + colour a`` with ``a = opacity * mask``; only
    where the mask is non-zero (most layers cover a small part of the surface)."""
    if not albedo.flags.c_contiguous:  # a view: reshape would copy, so blend it whole
        a = (mask * np.float32(opacity))[..., None]
        albedo += a * (np.asarray(colour, np.float32) - albedo)
        return
    flat_mask = mask.reshape(-1)
    where = np.flatnonzero(flat_mask > 1e-4)
    if where.size == 0:
        return
    flat = albedo.reshape(-1, 3)
    a = (flat_mask[where] * np.float32(opacity))[:, None]
    flat[where] += a * (np.asarray(colour, np.float32) - flat[where])


def _random_walk(rng: np.random.Generator, start: np.ndarray, heading: float, length: float, step: float,
                 wiggle: float) -> np.ndarray:
    """(N, 2) smooth random curve (mm) from ``start``: its curvature is smoothed white noise of
    about ``wiggle`` radians per mm."""
    n = max(2, int(length / step) + 1)
    width = max(1, round(2.0 / step))
    curvature = np.convolve(rng.normal(0.0, wiggle * np.sqrt(width), n + 2 * width), np.ones(width) / width, mode="same")
    theta = heading + np.cumsum(curvature[width: width + n]) * step
    steps = np.stack([np.cos(theta), np.sin(theta)], axis=1) * step
    return start + np.concatenate([[[0.0, 0.0]], np.cumsum(steps[:-1], axis=0)])


def _draw_curves(shape: tuple[int, int], curves_tex: list[np.ndarray], widths_tex: list[float]) -> np.ndarray:
    """Anti-aliased curves of (sub-texel) widths on a float32 [0, 1] mask."""
    mask = np.zeros(shape, np.uint8)
    for curve, width in zip(curves_tex, widths_tex):
        thickness = max(1, round(width))
        value = round(255 * min(1.0, width / thickness))
        cv2.polylines(mask, [_pts(curve)], False, value, thickness, cv2.LINE_AA, _SHIFT)
    return mask.astype(np.float32) * np.float32(1.0 / 255.0)


def _draw_ellipses(shape: tuple[int, int], centres_tex: np.ndarray, axes_tex: np.ndarray, angles: np.ndarray) -> np.ndarray:
    mask = np.zeros(shape, np.uint8)
    for (cx, cy), (a, b), ang in zip(centres_tex, axes_tex, angles):
        cv2.ellipse(mask, (round(cx * 16), round(cy * 16)),
                    (max(1, round(a * 16)), max(1, round(b * 16))), float(np.degrees(ang)),
                    0, 360, 255, -1, cv2.LINE_AA, _SHIFT)
    return mask.astype(np.float32) * np.float32(1.0 / 255.0)


def _flat(shape: tuple[int, int], colour: np.ndarray) -> np.ndarray:
    out = np.empty(shape + (3,), np.float32)
    out[...] = colour
    return out


def _tint(albedo: np.ndarray, field: np.ndarray, amount: float) -> None:
    """In place: multiply brightness by ``1 + amount * field``."""
    albedo *= (1.0 + np.float32(amount) * field)[..., None]


# ---------------------------------------------------------------- recipes


def light_board(rng: np.random.Generator, grid: Grid) -> Material:
    """White paper / light drape: faint mottling and fibre grain, matte."""
    shape, px = grid.shape, 1.0 / grid.spacing
    base = srgb_to_linear([(242, 241, 236), (225, 226, 222), (214, 224, 234), (238, 232, 214), (226, 232, 224)]
                          [int(rng.integers(5))]) * np.float32(rng.uniform(0.92, 1.0))
    albedo = _flat(shape, base)
    _tint(albedo, value_noise(rng, shape, 25 * px), 0.03)
    grain = fractal_noise(rng, shape, 0.6 * px, octaves=3)
    _tint(albedo, grain, 0.02)
    specular = np.full(shape, np.float32(rng.uniform(0.01, 0.04)), np.float32)
    bump = grain * np.float32(0.004) + value_noise(rng, shape, 8 * px) * np.float32(0.05)
    return Material(albedo=albedo, specular=specular, bump=bump, shininess=float(rng.uniform(5, 12)))


def dark_board(rng: np.random.Generator, grid: Grid) -> Material:
    """Dark cloth or card: a fine weave, little sheen (the low-contrast experiment)."""
    shape, px = grid.shape, 1.0 / grid.spacing
    base = srgb_to_linear([(62, 60, 66), (44, 50, 72), (70, 60, 54), (52, 68, 58), (40, 40, 44)]
                          [int(rng.integers(5))]) * np.float32(rng.uniform(0.9, 1.1))
    albedo = _flat(shape, base)
    _tint(albedo, value_noise(rng, shape, 20 * px), 0.06)
    u, v = np.meshgrid(np.arange(shape[1], dtype=np.float32), np.arange(shape[0], dtype=np.float32))
    period = rng.uniform(0.35, 0.8) * px
    angle = rng.uniform(0, np.pi)
    a = (np.cos(angle) * u + np.sin(angle) * v) * np.float32(2 * np.pi / period)
    b = (-np.sin(angle) * u + np.cos(angle) * v) * np.float32(2 * np.pi / period)
    weave = (np.sin(a) * np.sin(b)).astype(np.float32)
    if period < 2.5:  # finer than the texels can carry: keep only its average roughness
        weave *= np.float32(0.2)
    grain = fractal_noise(rng, shape, 0.8 * px, octaves=3)
    _tint(albedo, weave, 0.05)
    _tint(albedo, grain, 0.05)
    specular = np.full(shape, np.float32(rng.uniform(0.02, 0.06)), np.float32)
    bump = weave * np.float32(0.01) + value_noise(rng, shape, 10 * px) * np.float32(0.15)
    return Material(albedo=albedo, specular=specular, bump=bump, shininess=float(rng.uniform(6, 15)))


def noisy_board(rng: np.random.Generator, grid: Grid, thread_colour: np.ndarray) -> Material:
    """The light board littered with specks, stains and short thin lines (hairs, fibres, pen
    strokes), some the thread's own colour: distractors for the detector and the filter."""
    material = light_board(rng, grid)
    albedo = material.albedo
    shape, px = grid.shape, 1.0 / grid.spacing
    area = (shape[0] * shape[1]) * grid.spacing ** 2
    lo = np.array([0.0, 0.0])
    hi = np.array([shape[1], shape[0]], float)
    # stains: soft, translucent, a few millimetres
    n = int(rng.integers(8, 25) * area / 10000.0) + 4
    centres = rng.uniform(lo, hi, (n, 2))
    axes = rng.uniform(1.0, 6.0, (n, 2)) * px
    stains = _draw_ellipses(shape, centres, axes, rng.uniform(0, np.pi, n))
    stains = cv2.GaussianBlur(stains, (0, 0), 0.8 * px)
    stains *= 0.6 + 0.4 * value_noise(rng, shape, 2 * px)
    stain_colours = [(150, 120, 90), (120, 130, 160), (170, 110, 110), (140, 140, 140)]
    _blend(albedo, np.clip(stains, 0, 1), srgb_to_linear(stain_colours[int(rng.integers(4))]), rng.uniform(0.15, 0.4))
    # specks: small dark dots
    n = int(rng.uniform(150, 500) * area / 10000.0) + 20
    centres = rng.uniform(lo, hi, (n, 2))
    radius = rng.uniform(0.05, 0.35, n) * px
    specks = _draw_ellipses(shape, centres, np.stack([radius, radius * rng.uniform(0.6, 1.0, n)], 1), rng.uniform(0, np.pi, n))
    _blend(albedo, specks, srgb_to_linear((50, 45, 45)), rng.uniform(0.5, 0.9))
    # short thin lines, half of them in the thread's colour
    n = int(rng.uniform(15, 45) * area / 10000.0) + 5
    curves, widths = [], []
    for _ in range(n):
        start = rng.uniform(lo, hi)
        curve = _random_walk(rng, start / px, rng.uniform(0, 2 * np.pi), rng.uniform(2.0, 12.0), 0.2, 0.3)
        curves.append(curve * px)
        widths.append(rng.uniform(0.06, 0.35) * px)
    half = n // 2
    _blend(albedo, _draw_curves(shape, curves[:half], widths[:half]), srgb_to_linear((40, 38, 40)), rng.uniform(0.5, 0.9))
    _blend(albedo, _draw_curves(shape, curves[half:], widths[half:]), thread_colour, rng.uniform(0.5, 0.9))
    return material


def skin_pad(rng: np.random.Generator, grid: Grid, entry_uv: np.ndarray) -> Material:
    """Artificial skin (silicone suturing pad): pink-beige, mottled, pores, fine wrinkles, a soft
    sheen, often an incision near where the thread goes in, and a few old needle holes."""
    shape, px = grid.shape, 1.0 / grid.spacing
    base = srgb_to_linear([(232, 188, 168), (224, 174, 152), (238, 200, 186), (215, 160, 140), (226, 190, 160)]
                          [int(rng.integers(5))]) * np.float32(rng.uniform(0.92, 1.05))
    albedo = _flat(shape, base)
    mottle = value_noise(rng, shape, 8 * px)
    _tint(albedo, mottle, 0.012)
    albedo[..., 2] *= 1.0 + np.float32(0.012) * value_noise(rng, shape, 20 * px)  # faintly redder patches
    pores = smoothstep(1.6, 2.4, fractal_noise(rng, shape, 0.35 * px, octaves=2))
    _tint(albedo, pores, -0.12)
    wrinkles = np.zeros(shape, np.float32)
    angle = rng.uniform(0, np.pi)
    for k in range(2):
        w = stretched_noise(rng, shape, 6 * px, max(0.25 * px, 1.5), angle + k * rng.uniform(0.9, 1.4))
        wrinkles += np.clip(1.0 - np.abs(w) * 4.0, 0.0, 1.0) ** 2
    _tint(albedo, wrinkles, -0.04)
    bump = -pores * np.float32(0.01) - wrinkles * np.float32(0.015) + mottle * np.float32(0.02)
    if rng.random() < 0.6:
        heading = rng.uniform(0, 2 * np.pi)
        length = rng.uniform(15, 40)
        offset = rng.uniform(-3, 3, 2)
        start = entry_uv + offset - 0.5 * length * np.array([np.cos(heading), np.sin(heading)])
        cut = _random_walk(rng, start, heading, length, 0.3, 0.02)
        cut_tex = grid.to_local(cut)
        width = rng.uniform(0.1, 0.22) * px
        lips = cv2.GaussianBlur(_draw_curves(shape, [cut_tex], [4 * width]), (0, 0), 2 * width)
        core = _draw_curves(shape, [cut_tex], [width])
        _blend(albedo, core, srgb_to_linear((150, 72, 66)), 0.6)
        _tint(albedo, lips, -0.05)
        bump += lips * np.float32(0.05) - core * np.float32(0.05)
    holes = int(rng.integers(0, 7))
    if holes:
        centres = grid.to_local(rng.uniform(-25, 25, (holes, 2)) + entry_uv)
        radius = rng.uniform(0.15, 0.3, holes) * px
        hole = _draw_ellipses(shape, centres, np.stack([radius, radius], 1), np.zeros(holes))
        hole = cv2.GaussianBlur(hole, (0, 0), 0.1 * px + 0.5)
        _blend(albedo, hole, srgb_to_linear((110, 60, 55)), 0.7)
    specular = (np.float32(rng.uniform(0.06, 0.18)) * (1.0 + 0.5 * value_noise(rng, shape, 10 * px))).astype(np.float32)
    return Material(albedo=albedo, specular=np.clip(specular, 0, None), bump=bump.astype(np.float32),
                    shininess=float(rng.uniform(15, 35)))


def _half(shape: tuple[int, int]) -> tuple[int, int]:
    return (shape[0] + 1) // 2, (shape[1] + 1) // 2


def _upsample(fields: list[np.ndarray], shape: tuple[int, int]) -> list[np.ndarray]:
    """Half-resolution fields (smooth ones, cheaper to make there) at full resolution."""
    rows, cols = shape
    return [cv2.resize(f, (2 * f.shape[1], 2 * f.shape[0]), interpolation=cv2.INTER_LINEAR)[:rows, :cols] for f in fields]


def porcine(rng: np.random.Generator, grid: Grid) -> Material:
    """Porcine meat: pink-red muscle with faint fibre striations, creamy fat streaks and patches,
    translucent connective tissue, dark vessels and blood spots, and wet glints."""
    shape, px = grid.shape, 1.0 / grid.spacing
    meat = srgb_to_linear([(196, 96, 92), (205, 112, 106), (182, 74, 72), (212, 124, 116), (172, 62, 62)]
                          [int(rng.integers(5))]) * np.float32(rng.uniform(0.92, 1.05))
    fibre_angle = rng.uniform(0, np.pi)
    # the smooth layers at half resolution: brightness, hue, fat bands, where marbling is, film, wetness
    half, hpx = _half(shape), 0.5 * px
    patches = fractal_noise(rng, half, 10 * hpx, octaves=3)
    brightness = 1.0 + np.float32(0.05) * stretched_noise(rng, half, 12 * hpx, max(1.2 * hpx, 1.5), fibre_angle)
    brightness += np.float32(0.08) * patches
    hue = value_noise(rng, half, 12 * hpx)  # deeper red where blood-rich, a little purple elsewhere
    bands = stretched_noise(rng, half, 25 * hpx, 6 * hpx, fibre_angle + rng.normal(0, 0.2))
    bands += np.float32(0.3) * value_noise(rng, half, 4 * hpx)
    threshold = rng.uniform(1.0, 1.6)
    bands = smoothstep(threshold, threshold + 0.8, bands)
    marbled = smoothstep(0.0, 1.0, value_noise(rng, half, 12 * hpx))
    film = smoothstep(0.3, 1.5, stretched_noise(rng, half, 20 * hpx, 5 * hpx, fibre_angle + rng.normal(0, 0.5)))
    wet = smoothstep(0.5, 1.4, value_noise(rng, half, 6 * hpx))
    brightness, hue, bands, marbled, film, wet, patches = _upsample(
        [brightness, hue, bands, marbled, film, wet, patches], shape)
    # full resolution: fibres, thin fat veins along them (marbling), fat grain
    fibres = stretched_noise(rng, shape, 3 * px, max(0.2 * px, 2.0), fibre_angle)
    brightness += np.float32(0.035) * fibres
    albedo = _flat(shape, meat)
    albedo *= brightness[..., None]
    albedo[..., 0] *= 1.0 + np.float32(0.15) * hue
    albedo[..., 1] *= 1.0 - np.float32(0.08) * hue
    # marbling: fine fat flecks along the fibres where the meat is marbled
    flecks = stretched_noise(rng, shape, 6 * px, 0.8 * px, fibre_angle + rng.normal(0, 0.15))
    flecks = smoothstep(1.4, 2.2, flecks) * marbled
    fat = np.maximum(bands, flecks * np.float32(rng.uniform(0.3, 0.6)))
    fat *= np.float32(rng.uniform(0.75, 0.92))
    fat_colour = srgb_to_linear([(240, 226, 210), (242, 232, 206), (236, 216, 206)][int(rng.integers(3))])
    grain = value_noise(rng, shape, 1.0 * px)
    a = fat[..., None]
    albedo *= 1.0 - a
    albedo += (a * (1.0 + np.float32(0.05) * grain)[..., None]) * fat_colour
    # connective tissue: translucent whitish film in streaks
    _blend(albedo, film, srgb_to_linear((226, 206, 212)), rng.uniform(0.1, 0.3))
    # vessels: dark red branching curves
    curves, widths = [], []
    extent = np.array([shape[1], shape[0]]) * grid.spacing  # vessels drawn in grid-local mm
    for _ in range(int(rng.integers(3, 10))):
        start = rng.uniform(0, 1, 2) * extent
        main = _random_walk(rng, start, rng.uniform(0, 2 * np.pi), rng.uniform(8, 40), 0.3, 0.08)
        width = rng.uniform(0.2, 0.7)
        curves.append(main * px)
        widths.append(width * px)
        for _ in range(int(rng.integers(0, 3))):
            k = int(rng.integers(0, len(main)))
            branch = _random_walk(rng, main[k], rng.uniform(0, 2 * np.pi), rng.uniform(3, 12), 0.25, 0.12)
            curves.append(branch * px)
            widths.append(0.5 * width * px)
    vessels = cv2.GaussianBlur(_draw_curves(shape, curves, widths), (0, 0), 0.12 * px + 0.5)  # under a film
    _blend(albedo, vessels, srgb_to_linear([(130, 36, 44), (112, 42, 70)][int(rng.integers(2))]), rng.uniform(0.3, 0.6))
    # blood spots
    n = int(rng.integers(0, 6))
    if n:
        centres = rng.uniform(0, 1, (n, 2)) * np.array([shape[1], shape[0]])
        spots = _draw_ellipses(shape, centres, rng.uniform(0.5, 3.0, (n, 2)) * px, rng.uniform(0, np.pi, n))
        spots = cv2.GaussianBlur(spots, (0, 0), 0.5 * px)
        _blend(albedo, spots, srgb_to_linear((110, 18, 24)), rng.uniform(0.3, 0.6))
    # wet surface: a thin sheen everywhere, wet patches that glint (fine bumps break them up)
    specular = (np.float32(rng.uniform(0.015, 0.04)) + np.float32(rng.uniform(0.08, 0.25)) * wet).astype(np.float32)
    bump = fractal_noise(rng, shape, 0.7 * px, octaves=3)
    bump *= np.float32(0.012)
    bump += fibres * np.float32(0.002)
    bump += fat * np.float32(0.02)
    bump += vessels * np.float32(0.01)
    bump += patches * np.float32(0.05)
    return Material(albedo=albedo, specular=specular, bump=bump.astype(np.float32), shininess=float(rng.uniform(80, 200)))


def add_puncture(material: Material, grid: Grid, entry_uv: np.ndarray, direction_uv: np.ndarray, radius: float,
                 colour: np.ndarray) -> None:
    """In place: the hole the thread disappears into - a dark, slightly elongated spot about as
    wide as the thread just beyond the entry point (where the tube dips under), in a shallow
    dimple."""
    px = 1.0 / grid.spacing
    rows, cols = material.albedo.shape[:2]
    direction = np.asarray(direction_uv, float)
    centre = grid.to_local((np.asarray(entry_uv) + 2.2 * radius * direction)[None])[0]
    half = int(np.ceil(10 * radius * px)) + 4
    c0, r0 = int(centre[0]) - half, int(centre[1]) - half
    c1, r1 = c0 + 2 * half + 1, r0 + 2 * half + 1
    if c1 <= 0 or r1 <= 0 or c0 >= cols or r0 >= rows:
        return
    cc0, rr0, cc1, rr1 = max(c0, 0), max(r0, 0), min(c1, cols), min(r1, rows)
    local = centre - np.array([c0, r0])
    shape = (2 * half + 1, 2 * half + 1)
    angle = np.arctan2(direction[1], direction[0]) - grid.angle
    spot = _draw_ellipses(shape, local[None], np.array([[1.5 * radius * px, 1.1 * radius * px]]), np.array([angle]))
    spot = cv2.GaussianBlur(spot, (0, 0), 0.3 * radius * px + 0.5)
    halo = _draw_ellipses(shape, local[None], np.array([[4 * radius * px, 3 * radius * px]]), np.array([angle]))
    halo = cv2.GaussianBlur(halo, (0, 0), 1.5 * radius * px + 0.5)
    crop = (slice(rr0 - r0, rr1 - r0), slice(cc0 - c0, cc1 - c0))
    target = (slice(rr0, rr1), slice(cc0, cc1))
    albedo = material.albedo[target]
    _tint(albedo, halo[crop], -0.15)
    _blend(albedo, spot[crop], colour, 0.85)
    material.bump[target] -= halo[crop] * np.float32(0.8 * radius)
