"""The scenarios, after the paper's experiments (Sec. V, Figs. 9 and 12, Tables III, IV and VI).

``light`` and ``dark`` are the plain light and dark boards (the dark one of low contrast),
``noise`` the light board with specks, blobs and short thin lines, ``tissue`` an artificial skin
pad, and ``porcine`` meat with fat streaks, vessels and wet highlights, also under dim and bright
light. Each scenario is a `Style`: ranges that `draw_look` turns into one scene's concrete look.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .textures import srgb_to_linear

Range = tuple[float, float]

# Suture colours: sRGB, whether braided (a twist pattern, less shine), specular strength.
THREAD_COLOURS: dict[str, tuple[tuple[int, int, int], bool, float]] = {
    "violet": ((92, 52, 118), True, 0.25),  # dyed polyglactin (Vicryl)
    "blue": ((38, 58, 138), False, 0.6),  # polypropylene monofilament (Prolene)
    "black": ((22, 22, 26), True, 0.3),  # silk / nylon
    "green": ((32, 96, 62), True, 0.3),  # dyed polyester
    "white": ((226, 220, 204), True, 0.2),  # undyed
}


@dataclass(frozen=True)
class Style:
    """A scenario's ranges. ``exposure`` is the linear median brightness the camera aims for."""

    name: str
    background: str  # light_board, dark_board, noisy_board, skin_pad, porcine, plain
    thread_colours: tuple[str, ...]
    thread_weights: tuple[float, ...] | None = None
    relief_mm: Range = (0.3, 1.5)
    wavelength_mm: Range = (40.0, 90.0)
    bowl_radius_mm: Range = (400.0, 1500.0)
    tilt_deg: Range = (0.0, 30.0)
    key_light: Range = (0.7, 1.0)
    fill_light: Range = (0.2, 0.4)
    ambient: Range = (0.15, 0.3)
    light_elevation_deg: Range = (40.0, 75.0)
    light_radius_mm: Range = (40.0, 150.0)
    exposure: Range = (0.45, 0.65)
    full_well: Range = (4000.0, 15000.0)  # photo-electrons at full scale: lower is noisier
    read_noise: Range = (0.0005, 0.002)
    blur_px: Range = (0.45, 0.9)
    vignetting: Range = (0.3, 1.0)  # share of natural cos^4 falloff
    jpeg_probability: float = 0.2
    jpeg_quality: Range = (75.0, 95.0)
    bayer: bool = True
    plain_colour: tuple[int, int, int] = (200, 200, 200)  # only for background "plain"


@dataclass(frozen=True)
class Look:
    """One scene's concrete look, drawn from a `Style`."""

    style: Style
    thread_colour_name: str
    thread_albedo: np.ndarray
    thread_braided: bool
    thread_specular: float
    key_light: float
    fill_light: float
    ambient: float
    light_elevation: float  # radians
    light_azimuth: float
    light_distance_mm: float
    light_radius_mm: float
    exposure: float
    full_well: float
    read_noise: float
    blur_px: float
    vignetting: float
    jpeg_quality: int | None
    extra: dict = field(default_factory=dict)


_PORCINE_THREADS = ("violet", "blue", "black", "green", "white")
_PORCINE_WEIGHTS = (0.3, 0.25, 0.2, 0.15, 0.1)

STYLES: dict[str, Style] = {
    s.name: s
    for s in (
        Style("light", "light_board", ("violet", "blue", "black", "green")),
        Style("dark", "dark_board", ("violet", "blue", "black"), exposure=(0.035, 0.07),
              full_well=(2500.0, 8000.0), key_light=(0.4, 0.7), fill_light=(0.2, 0.35), ambient=(0.25, 0.4)),
        Style("noise", "noisy_board", ("violet", "blue", "black", "green")),
        Style("tissue", "skin_pad", ("violet", "blue", "black", "green", "white"), (0.3, 0.25, 0.2, 0.15, 0.1),
              relief_mm=(0.3, 1.2), wavelength_mm=(40.0, 90.0), bowl_radius_mm=(200.0, 800.0), exposure=(0.3, 0.45)),
        Style("porcine", "porcine", _PORCINE_THREADS, _PORCINE_WEIGHTS, relief_mm=(1.5, 4.0), wavelength_mm=(25.0, 50.0),
              bowl_radius_mm=(120.0, 400.0), exposure=(0.12, 0.2), light_radius_mm=(40.0, 150.0)),
        Style("porcine-dim", "porcine", _PORCINE_THREADS, _PORCINE_WEIGHTS, relief_mm=(1.5, 4.0), wavelength_mm=(25.0, 50.0),
              bowl_radius_mm=(120.0, 400.0), exposure=(0.04, 0.08), full_well=(1200.0, 3500.0), read_noise=(0.0015, 0.004),
              key_light=(0.5, 0.8), blur_px=(0.55, 1.0)),
        Style("porcine-bright", "porcine", _PORCINE_THREADS, _PORCINE_WEIGHTS, relief_mm=(1.5, 4.0), wavelength_mm=(25.0, 50.0),
              bowl_radius_mm=(120.0, 400.0), exposure=(0.28, 0.42), key_light=(1.0, 1.4), fill_light=(0.1, 0.25),
              ambient=(0.1, 0.2), light_radius_mm=(20.0, 80.0), full_well=(10000.0, 25000.0)),
    )
}

SCENARIOS: tuple[str, ...] = tuple(STYLES)

# A test style: a flat uniform board under even light, no texture, sensor noise or JPEG - for
# checking where the thread is drawn. Not one of SCENARIOS.
PLAIN = Style("plain", "plain", ("black",), relief_mm=(0.0, 0.0), bowl_radius_mm=(1e9, 1e9), tilt_deg=(0.0, 25.0),
              key_light=(0.0, 0.0), fill_light=(0.0, 0.0), ambient=(1.0, 1.0), exposure=(0.5, 0.5),
              full_well=(np.inf, np.inf), read_noise=(0.0, 0.0), blur_px=(0.6, 0.6), vignetting=(0.0, 0.0),
              jpeg_probability=0.0, bayer=False)


def _uniform(rng: np.random.Generator, r: Range) -> float:
    return float(r[0]) if r[0] == r[1] else float(rng.uniform(*r))


def draw_look(rng: np.random.Generator, style: Style, thread_colour: str | None = None) -> Look:
    """Draw one scene's look from ``style`` (the thread colour too unless given)."""
    if thread_colour is None:
        weights = np.asarray(style.thread_weights or [1.0] * len(style.thread_colours), float)
        thread_colour = style.thread_colours[int(rng.choice(len(weights), p=weights / weights.sum()))]
    rgb, braided, specular = THREAD_COLOURS[thread_colour]
    albedo = srgb_to_linear(rgb) * np.float32(rng.uniform(0.85, 1.1))
    if style.background == "plain":
        albedo = np.zeros(3, np.float32)
        specular = 0.0
        braided = False
    jpeg = round(rng.uniform(*style.jpeg_quality)) if rng.random() < style.jpeg_probability else None
    return Look(
        style=style, thread_colour_name=thread_colour, thread_albedo=albedo, thread_braided=braided,
        thread_specular=float(specular),
        key_light=_uniform(rng, style.key_light), fill_light=_uniform(rng, style.fill_light),
        ambient=_uniform(rng, style.ambient),
        light_elevation=np.deg2rad(_uniform(rng, style.light_elevation_deg)),
        light_azimuth=float(rng.uniform(0, 2 * np.pi)), light_distance_mm=float(rng.uniform(300, 700)),
        light_radius_mm=_uniform(rng, style.light_radius_mm), exposure=_uniform(rng, style.exposure),
        full_well=_uniform(rng, style.full_well), read_noise=_uniform(rng, style.read_noise),
        blur_px=_uniform(rng, style.blur_px), vignetting=_uniform(rng, style.vignetting), jpeg_quality=jpeg,
    )
