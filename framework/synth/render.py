"""Rendering one camera's view of a scene as linear radiance (before the sensor).

Per pixel of the distorted image: its undistorted ray (the inverse distortion map) is cast
against the tissue heightfield, the material is looked up where it lands (so textures live on
the 3D surface and both views agree) and shaded (Lambert + Blinn-Phong from a key point light, a
fill light from the camera side and ambient light). The thread's soft shadow and its contact
shadow darken the surface, then the thread is drawn over it as a shaded tube: for every pixel in
a band around its projection, the exact distance to the projected centreline gives the position
across the tube, hence the tube's normal (diffuse, specular, darker rim) and the pixel's
coverage (sub-pixel anti-aliasing). Distances are measured in the ideal image at each pixel's
undistorted position, which is the ideal image warped by the distortion model without a
resampling step.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from scipy.special import erf

from .raster import decimate, polyline_band
from .rig import CameraView
from .scenarios import Look
from .surface import Grid, cast_rays, sample
from .thread import ThreadPath

MAX_SEGMENT_PX = 2.0  # sagitta of a 2 px chord on the tightest bend (R >= 4 mm) is < 0.02 px
CONTACT_SHADOW_REACH = 2.5  # in thread radii beyond the tube's edge


@dataclass(frozen=True)
class Lights:
    """Lights in the tissue frame: a key point light (casts the thread's shadow), a fill light
    from near the cameras (direction), and ambient light."""

    key_position: np.ndarray  # (3,) mm
    key_intensity: float  # at ``key_reference_mm`` from the light
    key_reference_mm: float
    key_radius_mm: float
    fill_direction: np.ndarray  # (3,) unit, towards the light
    fill_intensity: float
    ambient: float


@dataclass(frozen=True)
class SceneGeometry:
    """Everything both views render: surface grids and material, the thread, its shadow, lights."""

    height_grid: Grid
    heights: np.ndarray  # (rows, cols) float32 mm
    height_slopes: tuple[np.ndarray, np.ndarray]  # dh/du, dh/dv on the height grid, float32
    texture_grid: Grid
    albedo: np.ndarray  # (rows, cols, 3) float32 linear BGR
    specular: np.ndarray  # (rows, cols) float32 specular strength
    bump_slopes: tuple[np.ndarray, np.ndarray]  # the bump map's slopes on the texture grid
    shininess: float
    tissue_to_left: tuple[np.ndarray, np.ndarray]  # X_left = A @ X_tissue + b
    thread: ThreadPath
    shadow_points: np.ndarray  # (K, 3) tissue frame, on the surface
    shadow_radius_mm: np.ndarray  # (K,)
    shadow_blur_mm: np.ndarray  # (K,)
    lights: Lights
    braid_pitch_mm: float
    contact_shadow: float  # strength of the darkening where the thread rests on the surface


@dataclass(frozen=True)
class ViewRender:
    radiance: np.ndarray  # (H, W, 3) float32 linear BGR
    rays: np.ndarray  # (H, W, 2) float32 undistorted normalized coordinates per pixel


def _camera_from_tissue(view: CameraView, geometry: SceneGeometry) -> tuple[np.ndarray, np.ndarray]:
    A, b = geometry.tissue_to_left
    return view.R @ A, view.R @ b + view.t


def _unit(x: np.ndarray, y: np.ndarray, z: np.ndarray) -> None:
    """Normalise the vector field (x, y, z) in place (float32 arrays)."""
    s = x * x
    s += y * y
    s += z * z
    np.sqrt(s, out=s)
    np.maximum(s, np.float32(1e-12), out=s)
    np.reciprocal(s, out=s)
    x *= s
    y *= s
    z *= s


def _dot_clamped(ax, ay, az, bx, by, bz) -> np.ndarray:
    out = ax * bx
    out += ay * by
    out += az * bz
    np.maximum(out, np.float32(0.0), out=out)
    return out


def _shade_surface(view: CameraView, geometry: SceneGeometry, rays: np.ndarray,
                   key_visibility: np.ndarray, occlusion: np.ndarray) -> np.ndarray:
    f32 = np.float32
    M, m = _camera_from_tissue(view, geometry)
    Mt = M.T.astype(np.float32)
    origin = -M.T @ m
    x, y = rays[..., 0].copy(), rays[..., 1].copy()
    du = Mt[0, 0] * x + Mt[0, 1] * y + Mt[0, 2]
    dv = Mt[1, 0] * x + Mt[1, 1] * y + Mt[1, 2]
    dw = Mt[2, 0] * x + Mt[2, 1] * y + Mt[2, 2]
    u, v, w, gu, gv = cast_rays(geometry.height_grid, geometry.heights, *geometry.height_slopes, origin, du, dv, dw)
    albedo, specular_strength, bump_u, bump_v = sample(
        geometry.texture_grid, [geometry.albedo, geometry.specular, *geometry.bump_slopes], u, v)
    gu += bump_u
    gv += bump_v
    # surface normal (-dh/du, -dh/dv, 1), normalised
    nw = gu * gu
    nw += gv * gv
    nw += f32(1.0)
    np.sqrt(nw, out=nw)
    np.reciprocal(nw, out=nw)
    nu = gu * nw
    np.negative(nu, out=nu)
    nv = gv * nw
    np.negative(nv, out=nv)
    # towards the camera
    vu = f32(origin[0]) - u
    vv = f32(origin[1]) - v
    vw = f32(origin[2]) - w
    _unit(vu, vv, vw)
    lights = geometry.lights
    kp = lights.key_position
    lu = f32(kp[0]) - u
    lv = f32(kp[1]) - v
    lw = f32(kp[2]) - w
    key = lu * lu
    key += lv * lv
    key += lw * lw
    np.reciprocal(key, out=key)
    key *= f32(lights.key_intensity * lights.key_reference_mm ** 2)
    key *= key_visibility
    _unit(lu, lv, lw)
    key_cos = _dot_clamped(nu, nv, nw, lu, lv, lw)
    f = lights.fill_direction.astype(np.float32)
    fill_cos = nu * f[0]
    fill_cos += nv * f[1]
    fill_cos += nw * f[2]
    np.maximum(fill_cos, f32(0.0), out=fill_cos)
    diffuse = nw * f32(0.4 * lights.ambient)
    diffuse += f32(0.6 * lights.ambient)
    diffuse += fill_cos * f32(lights.fill_intensity)
    diffuse += key * key_cos
    diffuse *= occlusion
    # Blinn-Phong highlights of both lights (normalised so shininess keeps the energy)
    lu += vu
    lv += vv
    lw += vw
    _unit(lu, lv, lw)
    key_spec = cv2.pow(_dot_clamped(nu, nv, nw, lu, lv, lw), geometry.shininess)
    key_spec *= key
    key_spec *= key_cos > 0
    vu += f[0]
    vv += f[1]
    vw += f[2]
    _unit(vu, vv, vw)
    fill_spec = cv2.pow(_dot_clamped(nu, nv, nw, vu, vv, vw), geometry.shininess)
    fill_spec *= f32(lights.fill_intensity)
    key_spec += fill_spec
    key_spec *= specular_strength
    key_spec *= occlusion
    key_spec *= f32((geometry.shininess + 8.0) / 8.0 * 0.5)
    albedo *= diffuse[..., None]
    albedo += key_spec[..., None]
    return albedo


def _interpolate(values: np.ndarray, band, keep: np.ndarray) -> np.ndarray:
    """Per band pixel, ``values`` (per kept vertex) interpolated along the nearest segment."""
    k = band.segment
    t = band.t if values.ndim == 1 else band.t[:, None]
    v = values[keep]
    return v[k] * (1 - t) + v[k + 1] * t


def _shadow_visibility(view: CameraView, geometry: SceneGeometry, ideal_map: np.ndarray) -> np.ndarray:
    """(H*W,) float32 share of the key light reaching each pixel past the thread (soft shadow:
    a band as wide as the thread, blurred by the light's size times the height above)."""
    height, width = ideal_map.shape[:2]
    visibility = np.ones(height * width, np.float32)
    A, b = geometry.tissue_to_left
    points = geometry.shadow_points @ A.T + b
    if len(points) < 2:
        return visibility
    depth = view.to_camera(points)[:, 2]
    scale = view.focal_px / depth
    radius = geometry.shadow_radius_mm * scale
    blur = np.maximum(geometry.shadow_blur_mm * scale, 0.35)
    distorted, ideal = view.project(points), view.project_ideal(points)
    keep = decimate(distorted, MAX_SEGMENT_PX)
    band = polyline_band(distorted[keep], ideal[keep], (radius + 3.0 * blur + 1.0)[keep], ideal_map)
    if not len(band):
        return visibility
    r = _interpolate(radius, band, keep)
    s = _interpolate(blur, band, keep) * np.float32(np.sqrt(2.0))
    d = np.abs(band.signed_distance)
    occluded = 0.5 * (erf((d + r) / s) - erf((d - r) / s))
    visibility[band.index] = 1.0 - occluded.astype(np.float32)
    return visibility


def _thread_band(view: CameraView, geometry: SceneGeometry, ideal_map: np.ndarray):
    A, b = geometry.tissue_to_left
    thread = geometry.thread
    points = thread.dense_points @ A.T + b
    cam = view.to_camera(points)
    scale = view.focal_px / cam[:, 2]
    r_px = thread.radius * scale
    elevation = thread.dense_elevation
    half_width_mm = np.where(elevation >= 0, thread.radius,
                             np.sqrt(np.maximum(thread.radius ** 2 - elevation ** 2, 0.0)))
    w_px = half_width_mm * scale
    distorted, ideal = view.project(points), view.project_ideal(points)
    keep = decimate(distorted, MAX_SEGMENT_PX)
    reach = w_px + CONTACT_SHADOW_REACH * r_px + 1.5
    band = polyline_band(distorted[keep], ideal[keep], reach[keep], ideal_map)
    return band, keep, cam, ideal, r_px, w_px


def _thread_colour(band, keep, cam, ideal, r_px, geometry: SceneGeometry, look: Look, view: CameraView,
                   mask: np.ndarray) -> np.ndarray:
    """(P, 3) linear radiance of the tube at band pixels ``mask``: the cylinder's normal from
    the position across it, lit by the scene's lights in this camera's frame."""
    sub_seg = band.segment[mask]
    t = band.t[mask][:, None]
    c = cam[keep]
    centre = c[sub_seg] * (1 - t) + c[sub_seg + 1] * t
    tangent_seg = c[1:] - c[:-1]
    tangent_seg /= np.linalg.norm(tangent_seg, axis=1, keepdims=True) + 1e-12
    # per segment: the side direction across the tube whose image points along (-dy, dx)
    mid = 0.5 * (c[1:] + c[:-1])
    view_dir = -mid / np.linalg.norm(mid, axis=1, keepdims=True)
    vperp = view_dir - (view_dir * tangent_seg).sum(1, keepdims=True) * tangent_seg
    vperp /= np.linalg.norm(vperp, axis=1, keepdims=True) + 1e-12
    side = np.cross(tangent_seg, vperp)
    ideal_kept = ideal[keep]
    seg2 = ideal_kept[1:] - ideal_kept[:-1]
    perp2 = np.stack([-seg2[:, 1], seg2[:, 0]], axis=1)
    # image direction of ``side`` at the midpoint (derivative of the pinhole projection)
    K = view.K
    img_side = np.stack([K[0, 0] * (side[:, 0] * mid[:, 2] - mid[:, 0] * side[:, 2]),
                         K[1, 1] * (side[:, 1] * mid[:, 2] - mid[:, 1] * side[:, 2])], axis=1)
    flip = np.where((img_side * perp2).sum(1) < 0, -1.0, 1.0)
    side *= flip[:, None]
    r = (r_px[keep][sub_seg] * (1 - t[:, 0]) + r_px[keep][sub_seg + 1] * t[:, 0])
    o = np.clip(band.signed_distance[mask] / r, -1.0, 1.0)
    across = np.sqrt(np.maximum(1.0 - o * o, 0.0))
    normal = o[:, None] * side[sub_seg] + across[:, None] * vperp[sub_seg]
    view_vec = -centre / np.linalg.norm(centre, axis=1, keepdims=True)
    M, mvec = _camera_from_tissue(view, geometry)
    lights = geometry.lights
    key_pos = M @ lights.key_position + mvec
    to_key = key_pos - centre
    dist_sq = (to_key ** 2).sum(1)
    to_key /= np.sqrt(dist_sq)[:, None]
    falloff = lights.key_reference_mm ** 2 / dist_sq
    fill = M @ lights.fill_direction
    key_cos = np.maximum((normal * to_key).sum(1), 0.0)
    fill_cos = np.maximum(normal @ fill, 0.0)
    diffuse = lights.ambient * (0.7 + 0.3 * across) + lights.fill_intensity * fill_cos + lights.key_intensity * falloff * key_cos
    shininess = 40.0 if look.thread_braided else 90.0
    h_key = to_key + view_vec
    h_key /= np.linalg.norm(h_key, axis=1, keepdims=True)
    h_fill = fill[None, :] + view_vec
    h_fill /= np.linalg.norm(h_fill, axis=1, keepdims=True)
    spec = (lights.key_intensity * falloff * np.maximum((normal * h_key).sum(1), 0.0) ** shininess * (key_cos > 0)
            + lights.fill_intensity * np.maximum((normal * h_fill).sum(1), 0.0) ** shininess)
    spec *= look.thread_specular * (shininess + 8.0) / 8.0 * 0.25
    albedo = np.broadcast_to(look.thread_albedo.astype(np.float64), (len(o), 3))
    if look.thread_braided:
        arc = geometry.thread.dense_arc[keep]
        s = arc[sub_seg] * (1 - t[:, 0]) + arc[sub_seg + 1] * t[:, 0]
        pitch = geometry.braid_pitch_mm
        pitch_px = pitch * view.focal_px / centre[:, 2]
        strength = 0.22 * np.clip((pitch_px - 2.0) / 3.0, 0.0, 1.0)
        braid = 1.0 + strength * np.sin(2 * np.pi * (s / pitch + 0.35 * np.arcsin(o) / np.pi * 2))
        albedo = albedo * braid[:, None]
    rim = 0.7 + 0.3 * across
    return (albedo * (diffuse * rim)[:, None] + spec[:, None]).astype(np.float32)


def render_view(view: CameraView, geometry: SceneGeometry, look: Look, rays: np.ndarray | None = None) -> ViewRender:
    """Linear radiance of one view (BGR, float32) and its per-pixel undistorted rays
    (``view.normalized_rays()``, computed unless given)."""
    width, height = view.size
    rays = view.normalized_rays() if rays is None else rays
    ideal_map = view.ideal_pixels(rays)
    visibility = _shadow_visibility(view, geometry, ideal_map)
    band, keep, cam, ideal, r_px, w_px = _thread_band(view, geometry, ideal_map)
    occlusion = np.ones(height * width, np.float32)
    w = _interpolate(w_px, band, keep)
    r = _interpolate(r_px, band, keep)
    d = np.abs(band.signed_distance)
    if geometry.contact_shadow > 0 and len(band):
        elevation = _interpolate(geometry.thread.dense_elevation, band, keep)
        radius = geometry.thread.radius
        contact = np.clip(1.0 - (elevation - radius) / (2.0 * radius), 0.0, 1.0)
        gap = np.maximum(d - w, 0.0)
        occlusion[band.index] = (1.0 - geometry.contact_shadow * contact * (r / (r + gap)) ** 2).astype(np.float32)
    radiance = _shade_surface(view, geometry, rays, visibility.reshape(height, width), occlusion.reshape(height, width))
    # coverage: the pixel's extent across the line [d - 1/2, d + 1/2] meeting the tube [-w, w]
    sd = band.signed_distance
    coverage = np.clip(np.minimum(sd + 0.5, w) - np.maximum(sd - 0.5, -w), 0.0, 1.0).astype(np.float32)
    covered = coverage > 0
    if covered.any():
        colour = _thread_colour(band, keep, cam, ideal, r_px, geometry, look, view, covered)
        flat = radiance.reshape(-1, 3)
        idx = band.index[covered]
        a = coverage[covered][:, None]
        flat[idx] = flat[idx] * (1.0 - a) + colour * a
    return ViewRender(radiance=radiance, rays=rays)
