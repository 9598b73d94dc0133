"""Rectification: point maps both ways, rows agree, the rectified geometry, images, the cache."""
from __future__ import annotations

import cv2
import numpy as np
import pytest
from helpers.stereo_rig import make_calibration, project, rotation
from suturekit.framework.calibration import Calibration
from suturekit.framework.errors import UsageError
from suturekit.framework.reconstruct import triangulate
from suturekit.framework.stereo import DEFAULT_ALPHA, Rectification, clear_cache

CALIB = make_calibration()
W, H = CALIB.image_size


def image_grid(step: int = 40) -> np.ndarray:
    """Points across the whole original image, the four corner pixels and the borders included."""
    xs = np.unique(np.concatenate([np.arange(0, W, step), [W - 1]])).astype(float)
    ys = np.unique(np.concatenate([np.arange(0, H, step), [H - 1]])).astype(float)
    gx, gy = np.meshgrid(xs, ys)
    return np.column_stack([gx.ravel(), gy.ravel()])


def points_in_front(n: int = 300, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return np.column_stack([rng.uniform(-30, 90, n), rng.uniform(-40, 40, n), rng.uniform(150, 300, n)])


@pytest.mark.parametrize("alpha", [DEFAULT_ALPHA, 0.0, 0.5])
@pytest.mark.parametrize("view", ["left", "right"])
def test_original_to_rectified_and_back_within_005_px_across_the_image(view, alpha):
    rect = Rectification.from_calibration(CALIB, alpha=alpha)
    grid = image_grid()
    back = rect.to_original(rect.to_rect(grid, view), view)
    error = np.linalg.norm(back - grid, axis=1)
    assert error.max() <= 0.05
    corners = np.array([[0, 0], [W - 1, 0], [0, H - 1], [W - 1, H - 1]], float)
    assert np.linalg.norm(rect.to_original(rect.to_rect(corners, view), view) - corners, axis=1).max() <= 0.05


@pytest.mark.parametrize("view", ["left", "right"])
def test_rectified_to_original_and_back(view):
    rect = Rectification.from_calibration(CALIB)
    rng = np.random.default_rng(3)
    pts = np.column_stack([rng.uniform(0, W - 1, 500), rng.uniform(0, H - 1, 500)])
    assert np.abs(rect.to_rect(rect.to_original(pts, view), view) - pts).max() <= 0.05


def test_to_rect_agrees_with_the_rectification_maps():
    # initUndistortRectifyMap's tables say where each rectified pixel comes from: to_original
    # must say the same, and to_rect must invert it.
    rect = Rectification.from_calibration(CALIB)
    map_x, map_y = rect.maps("right")
    rng = np.random.default_rng(4)
    x0, y0, w0, h0 = rect.valid_roi[1]
    cols = rng.integers(x0, x0 + w0, 200)
    rows = rng.integers(y0, y0 + h0, 200)
    rectified = np.column_stack([cols, rows]).astype(float)
    from_maps = np.column_stack([map_x[rows, cols], map_y[rows, cols]]).astype(float)
    assert np.abs(rect.to_original(rectified, "right") - from_maps).max() < 0.01
    assert np.abs(rect.to_rect(from_maps, "right") - rectified).max() < 0.01


def test_a_3d_point_lands_on_the_same_rectified_row_in_both_views():
    rect = Rectification.from_calibration(CALIB)
    X = points_in_front()
    left = rect.to_rect(project(CALIB, X, "left"), "left")
    right = rect.to_rect(project(CALIB, X, "right"), "right")
    assert np.abs(left[:, 1] - right[:, 1]).max() < 1e-3
    assert np.all(left[:, 0] - right[:, 0] > 0)  # positive disparity: the right camera is to the right


def test_rectified_geometry_triangulates_back_to_the_left_camera_frame():
    rect = Rectification.from_calibration(CALIB)
    X = points_in_front()
    left = rect.to_rect(project(CALIB, X, "left"), "left")
    right = rect.to_rect(project(CALIB, X, "right"), "right")
    uvd = np.column_stack([left[:, 0], left[:, 1], left[:, 0] - right[:, 0]])
    recovered = rect.rectified_to_left_camera(triangulate(uvd, rect))
    assert np.abs(recovered - X).max() < 1e-6
    assert np.allclose(rect.left_camera_to_rectified(recovered), triangulate(uvd, rect))


def test_focal_baseline_and_camera_matrices():
    rect = Rectification.from_calibration(CALIB)
    assert rect.size == (W, H)
    assert np.isclose(rect.baseline_mm, np.linalg.norm(CALIB.T))
    f = rect.focal_px
    assert np.isclose(rect.P1[0, 0], f) and np.isclose(rect.P2[1, 1], f)
    assert np.isclose(rect.P2[0, 3], -f * rect.baseline_mm)
    for view, P in (("left", rect.P1), ("right", rect.P2)):
        K = rect.camera_matrix(view)
        assert K.shape == (3, 3) and np.allclose(K, P[:, :3])
    assert np.allclose(rect.camera_matrix("left")[:2, 2], rect.camera_matrix("right")[:2, 2])  # zero disparity at infinity
    for R in (rect.R1, rect.R2):
        assert np.allclose(R @ R.T, np.eye(3)) and np.isclose(np.linalg.det(R), 1.0)
    with pytest.raises(ValueError):
        rect.camera_matrix("middle")


def test_default_alpha_keeps_every_original_pixel_in_view():
    # alpha = 1: the whole original image maps inside the rectified one (a thread at the border
    # stays visible); alpha = 0 crops some of it.
    for alpha, keeps_all in ((DEFAULT_ALPHA, True), (0.0, False)):
        rect = Rectification.from_calibration(CALIB, alpha=alpha)
        for view in ("left", "right"):
            q = rect.to_rect(image_grid(20), view)
            inside = (q[:, 0] >= -0.5) & (q[:, 0] <= W - 0.5) & (q[:, 1] >= -0.5) & (q[:, 1] <= H - 0.5)
            assert inside.all() == keeps_all


def test_rectify_image_moves_content_like_to_rect_and_replicates_the_border():
    rect = Rectification.from_calibration(CALIB)
    image = np.full((H, W), 200, np.uint8)
    spot = np.array([1500.0, 250.0])
    cv2.circle(image, tuple(int(v) for v in spot), 6, 20, -1, lineType=cv2.LINE_AA)
    out = rect.rectify_image(image, "left")
    assert out.shape == image.shape and out.dtype == image.dtype
    assert out.min() > 0 and np.all(out[0] == 200) and np.all(out[:, 0] == 200)  # no black margin
    dark = (200.0 - out.astype(float)).clip(0)
    ys, xs = np.nonzero(dark > 5)
    centroid = np.array([np.average(xs, weights=dark[ys, xs]), np.average(ys, weights=dark[ys, xs])])
    assert np.linalg.norm(centroid - rect.to_rect(spot, "left")[0]) < 0.3
    colour = rect.rectify_image(np.dstack([image] * 3), "right")
    assert colour.shape == (H, W, 3)
    with pytest.raises(ValueError):
        rect.rectify_image(np.zeros((10, 10), np.uint8), "left")


def test_rectifications_are_cached_per_calibration_and_alpha():
    clear_cache()
    a = Rectification.from_calibration(CALIB)
    assert Rectification.from_calibration(CALIB) is a
    same_values = Calibration(**{k: (np.copy(v) if isinstance(v, np.ndarray) else v) for k, v in vars(CALIB).items()})
    assert Rectification.from_calibration(same_values) is a
    assert Rectification.from_calibration(CALIB, alpha=0.0) is not a
    maps = a.maps("left")
    assert a.maps("left") is maps
    for alpha in (0.1, 0.2, 0.3, 0.4, 0.6):  # more than the cache holds
        Rectification.from_calibration(CALIB, alpha=alpha)
    assert Rectification.from_calibration(CALIB) is not a


def test_the_two_views_maps_are_computed_at_once(monkeypatch):
    """The runner rectifies the two views on two threads: neither waits for the other's maps
    (each computation here waits until the other one has started, so a shared lock would make
    the barrier time out)."""
    import threading
    from concurrent.futures import ThreadPoolExecutor

    import suturekit.framework.stereo as stereo

    clear_cache()
    rect = Rectification.from_calibration(CALIB, alpha=0.0)  # a fresh one, no maps yet
    expected = {v: cv2.initUndistortRectifyMap(*rect._original(v), rect.size, cv2.CV_32FC1) for v in ("left", "right")}
    both_started = threading.Barrier(2, timeout=5)
    real = cv2.initUndistortRectifyMap

    def waiting(*args):
        both_started.wait()
        return real(*args)

    monkeypatch.setattr(stereo.cv2, "initUndistortRectifyMap", waiting)
    with ThreadPoolExecutor(2) as pool:
        maps = dict(zip(("left", "right"), pool.map(rect.maps, ("left", "right"))))
    for v in ("left", "right"):
        assert all(np.array_equal(a, b) for a, b in zip(maps[v], expected[v]))
        assert rect.maps(v) is maps[v]  # cached


def test_resized_images_scale_the_intrinsics_and_other_aspects_are_refused():
    full = Rectification.from_calibration(CALIB)
    half = Rectification.from_calibration(CALIB, image_size=(W // 2, H // 2))
    assert half.size == (W // 2, H // 2)
    p = np.array([[400.0, 300.0], [1500.0, 900.0]])
    p_half = (p + 0.5) / 2 - 0.5
    # The same scene point: its rectified position scales with the image (up to rectification's
    # own choice of a common focal length, which scales too).
    assert np.abs((full.to_rect(p, "left") + 0.5) / 2 - 0.5 - half.to_rect(p_half, "left")).max() < 0.5
    assert np.isclose(half.baseline_mm, full.baseline_mm)
    with pytest.raises(UsageError, match="aspect"):
        Rectification.from_calibration(CALIB, image_size=(W, H // 2))


def test_a_vertical_rig_is_refused_and_bad_alpha_is_an_error():
    stacked = Calibration(
        image_size=(640, 480), K1=CALIB.K1, D1=CALIB.D1, K2=CALIB.K2, D2=CALIB.D2,
        R=rotation(0.5, 0, 0).T, T=np.array([[0.0], [-60.0], [0.0]]),
    )
    with pytest.raises(UsageError, match="vertical"):
        Rectification.from_calibration(stacked)
    with pytest.raises(ValueError):
        Rectification.from_calibration(CALIB, alpha=1.5)


def test_points_accept_a_single_point_and_empty_arrays():
    rect = Rectification.from_calibration(CALIB)
    assert rect.to_rect(np.array([100.0, 100.0]), "left").shape == (1, 2)
    assert rect.to_original(np.empty((0, 2)), "right").shape == (0, 2)
    with pytest.raises(ValueError):
        rect.to_rect(np.zeros((3, 3)), "left")


@pytest.mark.parametrize("seed", range(8))
def test_synthetic_scene_rigs_rectify_with_every_pixel_kept(seed):
    # The scene generator's rigs converge by ~10 degrees with strong distortion; on some of
    # them cv2.stereoRectify's own sizing (alpha = 1) returns a negative focal length.
    from suturekit.framework.synth import SCENARIOS, layout_scene

    calib = layout_scene(seed, SCENARIOS[seed % len(SCENARIOS)], 80.0).rig.calibration()
    rect = Rectification.from_calibration(calib)
    w, h = calib.image_size
    assert 0.3 * calib.K1[0, 0] < rect.focal_px < 1.2 * calib.K1[0, 0]
    xs, ys = np.meshgrid(np.linspace(0, w - 1, 17), np.linspace(0, h - 1, 9))
    grid = np.column_stack([xs.ravel(), ys.ravel()])
    for view in ("left", "right"):
        q = rect.to_rect(grid, view)
        assert np.all((q > -0.5) & (q < np.array([w, h]) - 0.5))
        assert np.abs(rect.to_original(q, view) - grid).max() <= 0.05


@pytest.mark.parametrize("view", ["left", "right"])
def test_valid_box_bounds_the_valid_mask(view):
    rect = Rectification.from_calibration(CALIB)
    for margin in (0, 2):
        valid = rect.valid_mask(view, margin)
        x0, y0, x1, y1 = rect.valid_box(view, margin)
        assert valid[y0:y1, x0:x1].sum() == valid.sum()
        assert valid[y0, x0:x1].any() and valid[y1 - 1, x0:x1].any()
        assert valid[y0:y1, x0].any() and valid[y0:y1, x1 - 1].any()
        assert rect.valid_box(view, margin) is rect.valid_box(view, margin)  # cached


@pytest.mark.parametrize("alpha", [DEFAULT_ALPHA, 0.5])
@pytest.mark.parametrize("view", ["left", "right"])
def test_valid_mask_is_the_maps_inside_the_image_eroded(view, alpha):
    """The definition, in plain numpy: the rectified pixels whose source lies within the original
    image (0 <= map <= size - 1), ``margin`` px inside (a square erosion)."""
    rect = Rectification.from_calibration(CALIB, alpha=alpha)
    map_x, map_y = rect.maps(view)
    inside = (map_x >= 0) & (map_x <= W - 1) & (map_y >= 0) & (map_y <= H - 1)
    assert 0 < inside.sum() < inside.size  # some of the frame is replicated border
    for margin in (0, 1, 3):
        expected = inside.copy()
        padded = np.pad(inside, margin, constant_values=True)  # the image edge erodes nothing
        for dy in range(2 * margin + 1):
            for dx in range(2 * margin + 1):
                expected &= padded[dy : dy + H, dx : dx + W]
        valid = rect.valid_mask(view, margin)
        assert valid.dtype == bool and not valid.flags.writeable
        np.testing.assert_array_equal(valid, expected)
