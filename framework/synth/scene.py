"""One synthetic stereo scene with exact ground truth: `generate_scene`.

Geometry (after the paper's rig, Sec. V): two distorted pinhole cameras 150-320 mm from the
tissue, focal 1400-3000 px, baseline 40-80 mm, about 0.05-0.15 mm per pixel; the tissue tilted
by up to 30 degrees; a thread of exact arc length (50, 80 or 100 mm unless given) and diameter
0.3-0.6 mm draped on it, framed with a margin of about 20 px in both images.

Frames: the tissue frame (``u, v`` on the table, ``w`` up) holds the surface, the thread and the
lights; ``X_left = A @ X_tissue + b`` places it in front of the left camera; the right camera is
``X_right = R @ X_left + T`` (the calibration). Truth is written in the left camera's frame and,
per view, in the original (distorted) pixels through ``cv2.projectPoints``.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..calibration import Calibration
from ..errors import UsageError
from . import textures
from .render import Lights, SceneGeometry, render_view
from .rig import (
    MM_PER_PX_RANGE,
    REFERENCE_WIDTH_PX,
    StereoRig,
    choose_focal_and_distance,
    sample_rig,
)
from .scenarios import PLAIN, SCENARIOS, STYLES, THREAD_COLOURS, Look, Style, draw_look
from .sensor import develop, median_luminance
from .surface import Heightfield, grid_over, sample_heightfield
from .thread import ThreadPath, make_thread

TRUTH_SCHEMA = "suturekit.truth/1"
PAPER_LENGTHS_MM = (50.0, 80.0, 100.0)
DIAMETER_RANGE_MM = (0.3, 0.6)
FRAME_MARGIN_PX = 20  # at 1280x720 and above; scaled down for smaller images
TIP_BOX_SIZE = (640, 480)
TIP_BOX_SIDE = 32  # the paper's label: a 32 px square at 640x480 (Sec. V-A)
_SCENE_ATTEMPTS = 40
TEXEL_PX = 1.25  # texel size in pixels at the working distance (the lens blur hides the rest)
_FIT_ITERATIONS = 16


@dataclass(frozen=True)
class Scene:
    """A rendered stereo pair (BGR uint8), its calibration and its truth (truth.json's dict)."""

    left: np.ndarray
    right: np.ndarray
    calibration: Calibration
    truth: dict


def resolve_style(scenario: str | Style) -> Style:
    if isinstance(scenario, Style):
        return scenario
    if scenario == PLAIN.name:
        return PLAIN
    if scenario not in STYLES:
        raise UsageError(f"unknown scenario '{scenario}' (scenarios: {', '.join(SCENARIOS)})")
    return STYLES[scenario]


def _scale_down(size: tuple[int, int]) -> float:
    return min(1.0, size[0] / REFERENCE_WIDTH_PX, size[1] / 720.0)


def frame_margin_px(size: tuple[int, int]) -> float:
    return max(4.0, round(FRAME_MARGIN_PX * _scale_down(size)))


def look_at(target: np.ndarray, distance: float, tilt: float, azimuth: float, roll: float) -> tuple[np.ndarray, np.ndarray]:
    """``(A, b)`` with ``X_left = A @ X_tissue + b`` for a camera ``distance`` from ``target``,
    its axis ``tilt`` from the surface normal (towards ``azimuth``), rolled by ``roll``."""
    towards_camera = np.array([np.sin(tilt) * np.cos(azimuth), np.sin(tilt) * np.sin(azimuth), np.cos(tilt)])
    centre = target + distance * towards_camera
    z = -towards_camera
    helper = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x0 = np.cross(helper, z)
    x0 /= np.linalg.norm(x0)
    x = np.cos(roll) * x0 + np.sin(roll) * np.cross(z, x0)
    y = np.cross(z, x)
    A = np.stack([x, y, z])
    return A, -A @ centre


@dataclass(frozen=True)
class _Placement:
    tissue_to_left: tuple[np.ndarray, np.ndarray]
    rig: StereoRig
    mm_per_px: float


def _visible_points(thread: ThreadPath) -> np.ndarray:
    return thread.dense_points[thread.dense_arc <= thread.length + 1e-9]


def _fits(rig: StereoRig, points_left: np.ndarray, radius: float, size: tuple[int, int], margin: float):
    """Whether the thread (with its tube radius) lies inside both frames with ``margin``; and,
    per view, the bounding box of the projection."""
    width, height = size
    boxes, ok = [], True
    for view in (rig.left, rig.right):
        depth = view.to_camera(points_left)[:, 2]
        if np.any(depth <= 1.0):
            return False, None
        px = view.project(points_left)
        r = radius * view.focal_px / depth
        lo = (px - r[:, None]).min(axis=0)
        hi = (px + r[:, None]).max(axis=0)
        boxes.append((lo, hi))
        ok &= bool(lo[0] >= margin and lo[1] >= margin and hi[0] <= width - 1 - margin and hi[1] <= height - 1 - margin)
    return ok, boxes


def _place_cameras(rng: np.random.Generator, size: tuple[int, int], thread: ThreadPath, style: Style) -> _Placement | None:
    """Frame the thread in both views: pick the scale (mm per px) for a random fill of the image,
    a focal and distance for it, the tilt and roll, then re-centre and back off until it fits."""
    width, height = size
    margin = frame_margin_px(size)
    points = _visible_points(thread)
    target = np.array([*(0.5 * (points[:, :2].min(0) + points[:, :2].max(0))), points[:, 2].mean()])
    tilt = np.deg2rad(rng.uniform(*style.tilt_deg))
    azimuth, roll = rng.uniform(0, 2 * np.pi, size=2)
    fill = rng.uniform(0.5, 0.85)
    rig_seed, focal_seed = (int(x) for x in rng.integers(0, 2**63 - 1, size=2))
    avail = np.array([width - 1 - 2 * margin, height - 1 - 2 * margin], float)
    # scale from a provisional ideal camera (f = 1000 px at 100 mm: 0.1 mm/px)
    A, b = look_at(target, 100.0, tilt, azimuth, roll)
    cam = points @ A.T + b
    px = 1000.0 * cam[:, :2] / cam[:, 2:3]
    extent_mm = (px.max(0) - px.min(0)) * 0.1
    lo, hi = (v / _scale_down(size) for v in MM_PER_PX_RANGE)
    mm_per_px = float(np.clip((extent_mm / (fill * avail)).max(), lo, hi))
    focal, distance = choose_focal_and_distance(np.random.default_rng(focal_seed), size, mm_per_px)
    for _ in range(_FIT_ITERATIONS):
        A, b = look_at(target, distance, tilt, azimuth, roll)
        rig = sample_rig(np.random.default_rng(rig_seed), size, focal, distance)
        points_left = points @ A.T + b
        ok, boxes = _fits(rig, points_left, thread.radius, size, margin)
        if ok:
            return _Placement(tissue_to_left=(A, b), rig=rig, mm_per_px=distance / focal)
        if boxes is None:
            return None
        need = max(float(((hi_ - lo_) / avail).max()) for lo_, hi_ in boxes)
        if need > 0.97:
            distance *= need / 0.92
        # shift the aim so the two boxes sit symmetrically about the image centres
        offset = np.mean([0.5 * (lo_ + hi_) - np.array([(width - 1) / 2, (height - 1) / 2]) for lo_, hi_ in boxes], axis=0)
        delta_cam = np.array([offset[0], offset[1], 0.0]) * distance / focal
        target = target + A.T @ delta_cam
    return None


def _crosses_in_image(rig: StereoRig, points_left: np.ndarray, thread: ThreadPath, clearance: float) -> bool:
    """Whether two parts of the thread far apart along it come within a thread width (plus
    2 px) of each other in either image."""
    arc = thread.dense_arc[: len(points_left)]
    step = max(1, round(0.5 / max(arc[1] - arc[0], 1e-9)))
    pts, s = points_left[::step], arc[::step]
    far = np.abs(s[:, None] - s[None, :]) >= 2.5 * clearance
    for view in (rig.left, rig.right):
        px = view.project(pts)
        r = thread.radius * view.focal_px / view.to_camera(pts)[:, 2]
        d = np.linalg.norm(px[:, None, :] - px[None, :, :], axis=-1)
        if np.any((d < 2 * r.max() + 2.0) & far):
            return True
    return False


def _shadow(thread: ThreadPath, heightfield: Heightfield, light: np.ndarray, light_radius: float):
    """Where the key light throws the thread's centreline on the surface, the shadow's half
    width and its blur (penumbra), in the tissue frame."""
    visible = thread.dense_elevation > 0
    step = max(1, round(0.3 / max(thread.dense_arc[1] - thread.dense_arc[0], 1e-9)))
    P = thread.dense_points[visible][::step]
    away = P - light
    shadow = P.copy()
    shadow[:, 2] = heightfield.height(P[:, 0], P[:, 1])
    for _ in range(5):
        lam = (heightfield.height(shadow[:, 0], shadow[:, 1]) - P[:, 2]) / away[:, 2]
        shadow = P + np.maximum(lam, 0.0)[:, None] * away
    to_light = np.linalg.norm(away, axis=1)
    drop = np.linalg.norm(shadow - P, axis=1)
    radius = thread.radius * (to_light + drop) / to_light
    blur = 0.5 * light_radius * drop / to_light + 0.02
    return shadow, radius, blur


def _material(style: Style, look: Look, rng: np.random.Generator, grid, entry_uv: np.ndarray) -> textures.Material:
    kind = style.background
    if kind == "light_board":
        return textures.light_board(rng, grid)
    if kind == "dark_board":
        return textures.dark_board(rng, grid)
    if kind == "noisy_board":
        return textures.noisy_board(rng, grid, look.thread_albedo)
    if kind == "skin_pad":
        return textures.skin_pad(rng, grid, entry_uv)
    if kind == "porcine":
        return textures.porcine(rng, grid)
    if kind == "plain":
        shape = grid.shape
        albedo = np.empty(shape + (3,), np.float32)
        albedo[...] = textures.srgb_to_linear(style.plain_colour)
        zeros = np.zeros(shape, np.float32)
        return textures.Material(albedo=albedo, specular=zeros, bump=zeros.copy(), shininess=10.0)
    raise ValueError(f"unknown background recipe {kind!r}")


def _footprint(rig: StereoRig, tissue_to_left, rays: dict, heightfield: Heightfield, w_guess: float) -> np.ndarray:
    """(N, 2) tissue-plane points outlining what the cameras see of the surface: where the
    border rays of both images meet it (first at a guessed height, then at the lowest and
    highest height found in that region)."""
    A, b = tissue_to_left
    origins, directions = [], []
    for name, view in rig.views().items():
        r = rays[name]
        step = max(1, min(r.shape[:2]) // 64)
        border = np.concatenate([r[0, ::step], r[-1, ::step], r[::step, 0], r[::step, -1], r[-1:, -1]]).astype(np.float64)
        M = view.R @ A
        origin = -M.T @ (view.R @ b + view.t)
        dirs = np.concatenate([border, np.ones((len(border), 1))], axis=1) @ M  # rows: M^T d
        origins.append(np.broadcast_to(origin, dirs.shape))
        directions.append(dirs)
    origin = np.concatenate(origins)
    dirs = np.concatenate(directions)

    def meet(w: float) -> np.ndarray:
        t = (w - origin[:, 2]) / dirs[:, 2]
        return (origin + np.maximum(t, 0.0)[:, None] * dirs)[:, :2]

    first = meet(w_guess)
    lo, hi = first.min(axis=0), first.max(axis=0)
    uu, vv = np.meshgrid(np.linspace(lo[0], hi[0], 48), np.linspace(lo[1], hi[1], 48))
    heights = heightfield.height(uu, vv)
    return np.concatenate([meet(float(heights.min()) - 0.5), meet(float(heights.max()) + 0.5)])


def _tip_box(tip: np.ndarray, size: tuple[int, int]) -> list[float]:
    """The paper's tip label: a 32 px square about the tip in the image resized to 640x480
    (pixel-centre convention of ``cv2.resize``), clipped to that image."""
    sx, sy = TIP_BOX_SIZE[0] / size[0], TIP_BOX_SIZE[1] / size[1]
    cx = (tip[0] + 0.5) * sx - 0.5
    cy = (tip[1] + 0.5) * sy - 0.5
    h = TIP_BOX_SIDE / 2
    x0, x1 = np.clip([cx - h, cx + h], 0, TIP_BOX_SIZE[0] - 1)
    y0, y1 = np.clip([cy - h, cy + h], 0, TIP_BOX_SIZE[1] - 1)
    return [round(float(x0), 3), round(float(y0), 3), round(float(x1), 3), round(float(y1), 3)]


def _rounded(a: np.ndarray, digits: int = 6) -> list:
    return np.round(np.asarray(a, np.float64), digits).tolist()


def _view_truth(view, points_left: np.ndarray, size: tuple[int, int]) -> dict:
    px = view.project(points_left)
    return {
        "tip_px": _rounded(px[0]),
        "end_px": _rounded(px[-1]),
        "centerline_px": _rounded(px),
        "tip_box_640x480": _tip_box(px[0], size),
    }


def _check_size(size) -> tuple[int, int]:
    try:
        width, height = (int(v) for v in size)
    except (TypeError, ValueError):
        raise UsageError(f"image size must be (width, height), got {size!r}") from None
    if not (64 <= width <= 8192 and 64 <= height <= 8192):
        raise UsageError(f"image size {width}x{height} is out of range (64 to 8192 px a side)")
    return width, height


@dataclass(frozen=True)
class Layout:
    """A scene before rendering: its look, surface, thread and framed rig (fast to compute)."""

    seed: int
    style: Style
    look: Look
    size: tuple[int, int]
    length: float
    diameter: float
    heightfield: Heightfield
    thread: ThreadPath
    rig: StereoRig
    tissue_to_left: tuple[np.ndarray, np.ndarray]
    mm_per_px: float
    streams: tuple  # SeedSequences for the texture, lights and the two sensors

    def points_left(self) -> np.ndarray:
        """The truth centreline (tip first) in the left camera's frame, mm."""
        A, b = self.tissue_to_left
        return self.thread.truth_points @ A.T + b

    def truth(self) -> dict:
        """truth.json's dict."""
        points_left = self.points_left()
        return {
            "schema": TRUTH_SCHEMA,
            "scenario": self.style.name,
            "seed": self.seed,
            "diameter_mm": round(self.diameter, 6),
            "length_mm": self.length,
            "thread_colour": self.look.thread_colour_name,
            "image_size": [self.size[0], self.size[1]],
            "points_mm": _rounded(points_left),
            "left": _view_truth(self.rig.left, points_left, self.size),
            "right": _view_truth(self.rig.right, points_left, self.size),
        }


def layout_scene(seed: int, scenario: str | Style = "light", length_mm: float | None = None,
                 size: tuple[int, int] = (1280, 720), thread_colour: str | None = None) -> Layout:
    """Everything of `generate_scene` but the pictures: the look, surface, thread and rig."""
    style = resolve_style(scenario)
    size = _check_size(size)
    seed = int(seed)
    if seed < 0:
        raise UsageError(f"seed must be a non-negative integer (got {seed})")
    if length_mm is not None and not (5.0 <= float(length_mm) <= 400.0):
        raise UsageError(f"thread length must be between 5 and 400 mm (got {length_mm})")
    if thread_colour is not None and thread_colour not in THREAD_COLOURS:
        raise UsageError(f"unknown thread colour '{thread_colour}' (colours: {', '.join(THREAD_COLOURS)})")
    geometry_ss, look_ss, *render_ss = np.random.SeedSequence(seed).spawn(6)
    geometry_rng, look_rng = np.random.default_rng(geometry_ss), np.random.default_rng(look_ss)
    length = float(length_mm) if length_mm is not None else float(geometry_rng.choice(PAPER_LENGTHS_MM))
    diameter = float(geometry_rng.uniform(*DIAMETER_RANGE_MM))
    look = draw_look(look_rng, style, thread_colour)
    clearance = max(3.0, 8.0 * diameter)
    heightfield = sample_heightfield(geometry_rng, geometry_rng.uniform(*style.relief_mm),
                                     geometry_rng.uniform(*style.wavelength_mm), geometry_rng.uniform(*style.bowl_radius_mm))
    for _ in range(_SCENE_ATTEMPTS):
        thread = make_thread(geometry_rng, heightfield, length, diameter, clearance)
        placement = _place_cameras(geometry_rng, size, thread, style)
        if placement is None:
            continue
        A, b = placement.tissue_to_left
        if not _crosses_in_image(placement.rig, _visible_points(thread) @ A.T + b, thread, clearance):
            break
    else:
        raise RuntimeError(f"could not frame a thread of {length} mm in {size[0]}x{size[1]} images (seed {seed})")
    return Layout(seed=seed, style=style, look=look, size=size, length=length, diameter=diameter,
                  heightfield=heightfield, thread=thread, rig=placement.rig, tissue_to_left=placement.tissue_to_left,
                  mm_per_px=placement.mm_per_px, streams=tuple(render_ss))


def render_layout(layout: Layout) -> Scene:
    """Paint, light and photograph a `Layout` with both cameras."""
    style, look, thread, rig, heightfield = layout.style, layout.look, layout.thread, layout.rig, layout.heightfield
    texture_rng, light_rng, left_rng, right_rng = (np.random.default_rng(s) for s in layout.streams)
    A, b = layout.tissue_to_left
    rays = {name: view.normalized_rays() for name, view in rig.views().items()}

    # surface grids over what the cameras see, turned to the left image's axes
    outline = _footprint(rig, (A, b), rays, heightfield, float(thread.truth_points[:, 2].mean()))
    angle = float(np.arctan2(A[0, 1], A[0, 0]))  # the image x axis on the tissue plane
    height_grid = grid_over(outline, angle, 0.25, 800, margin=3.0)
    mesh_u, mesh_v = height_grid.mesh()
    heights = heightfield.height(mesh_u, mesh_v).astype(np.float32)
    slopes = tuple(g.astype(np.float32) for g in heightfield.gradient(mesh_u, mesh_v))
    texture_grid = grid_over(outline, angle, TEXEL_PX * layout.mm_per_px, 3200, margin=1.0)
    entry = thread.truth_points[-1]
    material = _material(style, look, texture_rng, texture_grid, entry[:2])
    into = thread.truth_points[-1, :2] - thread.truth_points[-8, :2]
    puncture = textures.srgb_to_linear((70, 25, 25) if style.background in ("porcine", "skin_pad") else (45, 45, 45))
    textures.add_puncture(material, texture_grid, entry[:2], into / (np.linalg.norm(into) + 1e-12), thread.radius, puncture)

    # lights: a key light above at a random elevation and azimuth, a fill from the cameras
    target = thread.truth_points.mean(axis=0)
    el, az = look.light_elevation, look.light_azimuth
    key_position = target + look.light_distance_mm * np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
    cameras_mid = 0.5 * (A.T @ (rig.left.centre_in_left - b) + A.T @ (rig.right.centre_in_left - b))
    fill_direction = cameras_mid - target + light_rng.normal(0, 30.0, 3)
    fill_direction /= np.linalg.norm(fill_direction)
    lights = Lights(key_position=key_position, key_intensity=look.key_light, key_reference_mm=look.light_distance_mm,
                    key_radius_mm=look.light_radius_mm, fill_direction=fill_direction,
                    fill_intensity=look.fill_light, ambient=look.ambient)
    shadow_points, shadow_radius, shadow_blur = _shadow(thread, heightfield, key_position, look.light_radius_mm)
    geometry = SceneGeometry(
        height_grid=height_grid, heights=heights, height_slopes=slopes, texture_grid=texture_grid,
        albedo=material.albedo, specular=material.specular.astype(np.float32),
        bump_slopes=material.bump_slopes(texture_grid.spacing), shininess=material.shininess,
        tissue_to_left=(A, b), thread=thread, shadow_points=shadow_points, shadow_radius_mm=shadow_radius,
        shadow_blur_mm=shadow_blur, lights=lights,
        braid_pitch_mm=float(light_rng.uniform(0.5, 0.9)) * layout.diameter / 0.4,
        contact_shadow=0.0 if style.background == "plain" else 0.5,
    )
    renders = {name: render_view(view, geometry, look, rays[name]) for name, view in rig.views().items()}
    gain = look.exposure / max(median_luminance(renders["left"].radiance), 1e-6)
    left = develop(renders["left"].radiance, renders["left"].rays, look, gain, left_rng)
    right = develop(renders["right"].radiance, renders["right"].rays, look, gain * right_rng.uniform(0.97, 1.03), right_rng)
    return Scene(left=left, right=right, calibration=rig.calibration(), truth=layout.truth())


def generate_scene(seed: int, scenario: str | Style = "light", length_mm: float | None = None,
                   size: tuple[int, int] = (1280, 720), thread_colour: str | None = None) -> Scene:
    """Render one stereo scene of ``scenario`` (one of `SCENARIOS`) from ``seed``.

    ``length_mm``: the thread's exact 3D arc length (default: 50, 80 or 100 mm, drawn);
    ``size``: (width, height) of both images; ``thread_colour``: one of violet, blue, black,
    green, white (default: drawn from the scenario's colours). Same arguments, same bytes.
    """
    return render_layout(layout_scene(seed, scenario, length_mm, size, thread_colour))
