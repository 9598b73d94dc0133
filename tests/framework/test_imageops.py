"""Grey conversion and polarity detection."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from suturekit.framework.imageops import auto_polarity, sample_cubic, sample_cubic_window, to_float, to_gray, unit_float


def test_uint8_and_uint16_scale_to_unit_range():
    values = np.array([[0, 1, 128, 255]], np.uint8)
    np.testing.assert_allclose(to_gray(values), values / 255.0, rtol=1e-6)
    wide = np.array([[0, 1, 32768, 65535]], np.uint16)
    np.testing.assert_allclose(to_gray(wide), wide / 65535.0, rtol=1e-6)
    assert to_gray(values).dtype == np.float32 and to_gray(wide).dtype == np.float32


def test_float_is_clipped_and_nan_becomes_zero():
    values = np.array([[-0.5, 0.25, 1.5, np.nan, np.inf, -np.inf]])
    np.testing.assert_array_equal(
        to_gray(values), np.array([[0.0, 0.25, 1.0, 0.0, 1.0, 0.0]], np.float32)
    )


def test_bool_is_zero_or_one():
    np.testing.assert_array_equal(to_gray(np.array([[True, False]])), [[1.0, 0.0]])


def test_bgr_uses_opencv_weights():
    bgr = np.zeros((2, 3, 3), np.uint8)
    bgr[0, 0] = (255, 0, 0)  # pure blue in OpenCV's order
    bgr[0, 1] = (0, 0, 255)  # pure red
    bgr[1, :] = (10, 200, 90)
    gray = to_gray(bgr)
    assert gray.shape == (2, 3)
    assert gray[0, 0] == pytest.approx(0.114, abs=1e-3) and gray[0, 1] == pytest.approx(
        0.299, abs=1e-3
    )
    np.testing.assert_allclose(gray, cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY) / 255.0, atol=1 / 255)


def test_bgra_ignores_alpha_and_single_channel_is_grey():
    bgr = np.random.default_rng(0).random((4, 5, 3)).astype(np.float32)
    bgra = np.dstack([bgr, np.zeros((4, 5), np.float32)])
    np.testing.assert_allclose(to_gray(bgra), to_gray(bgr), atol=1e-6)
    single = bgr[:, :, :1]
    np.testing.assert_array_equal(to_gray(single), bgr[:, :, 0])


@pytest.mark.parametrize(
    "image",
    [np.zeros((4, 5, 2)), np.zeros((4,)), np.zeros((2, 3, 4, 1)), np.zeros((4, 5), np.int32)],
)
def test_rejects_other_shapes_and_dtypes(image):
    with pytest.raises(ValueError):
        to_gray(image)


def test_result_is_a_new_array():
    image = np.full((3, 3), 0.5, np.float32)
    to_gray(image)[0, 0] = 0.0
    assert image[0, 0] == 0.5


def thread_scene(dark: bool, seed: int = 0, shape=(120, 160)) -> tuple[np.ndarray, np.ndarray]:
    """A noisy textured background with one 5-px thread ending at the returned tip (x, y)."""
    rng = np.random.default_rng(seed)
    background = 0.5 + 0.1 * cv2.GaussianBlur(
        rng.standard_normal(shape).astype(np.float32), (0, 0), 4.0
    )
    canvas = np.zeros(shape, np.uint8)
    tip = np.array([70.0, 60.0])
    cv2.line(canvas, (20, 100), (70, 60), 255, thickness=5)
    thread = canvas.astype(np.float32) / 255.0
    image = (
        background
        + (-0.3 if dark else 0.3) * thread
        + rng.normal(0, 0.02, shape).astype(np.float32)
    )
    return np.clip(image, 0, 1), tip


@pytest.mark.parametrize("seed", range(3))
def test_polarity_near_the_tip(seed):
    for dark in (True, False):
        image, tip = thread_scene(dark, seed)
        expected = "dark" if dark else "bright"
        assert auto_polarity(image, tip) == expected
        # A detector a couple of pixels off still lands on a few thread pixels.
        assert auto_polarity(image, tip + np.array([2.0, -2.0])) == expected


def test_polarity_without_a_tip_uses_the_whole_image():
    for dark in (True, False):
        image, _ = thread_scene(dark)
        assert auto_polarity(image) == ("dark" if dark else "bright")
        assert auto_polarity(image, None) == ("dark" if dark else "bright")


def test_polarity_near_the_border_and_off_the_image():
    image, _ = thread_scene(dark=False)
    image = np.ascontiguousarray(image[40:, 50:])  # the tip is now at (20, 20), near the corner
    assert auto_polarity(image, np.array([20.0, 20.0])) == "bright"
    assert auto_polarity(image, np.array([-500.0, 900.0])) == "bright"  # falls back on the image


def test_polarity_on_a_flat_image_is_the_papers_case():
    assert auto_polarity(np.full((30, 30), 0.5, np.float32), np.array([15.0, 15.0])) == "dark"


def test_tip_contrast_is_the_threads_level_against_its_ring():
    from suturekit.framework.imageops import tip_contrast

    image = np.full((60, 60), 0.6, np.float32)
    image[:, 28:33] = 0.45  # a dark band through the tip, 0.15 below the background
    tip = np.array([30.0, 30.0])
    assert tip_contrast(image, tip, "dark") == pytest.approx(0.15, abs=1e-6)
    assert tip_contrast(image, tip, "dark", level=0.5) == pytest.approx(0.1, abs=1e-6)
    assert tip_contrast(image, np.array([-500.0, 900.0]), "dark") is None


def test_sample_cubic_is_exact_on_pixels_and_halfway_along_a_ramp():
    from suturekit.framework.imageops import sample_cubic

    rng = np.random.default_rng(3)
    field = rng.random((20, 30)).astype(np.float32)
    on_pixels = np.array([[0, 0], [29, 19], [7, 11]], np.float64)
    np.testing.assert_allclose(sample_cubic(field, on_pixels), field[[0, 19, 11], [0, 29, 7]], atol=1e-5)
    ramp = np.tile(np.arange(30, dtype=np.float32) * 0.5, (20, 1))  # 0.5 per column
    # halfway between pixels (where OpenCV's kernel, a = -0.75, is symmetric and so exact on a ramp)
    between = np.array([[[3.5, 5.0], [10.5, 7.5]]])  # (1, 2, 2): the leading shape is kept
    values = sample_cubic(ramp, between)
    assert values.shape == (1, 2)
    np.testing.assert_allclose(values, [[1.75, 5.25]], atol=1e-4)
    # elsewhere it leans by at most ~0.05 px
    quarter = sample_cubic(ramp, np.array([[3.25, 5.0]]))
    assert abs(quarter[0] / 0.5 - 3.25) < 0.06


def test_polarity_at_tip_reads_the_window_round_the_tip_as_auto_polarity_does():
    from suturekit.framework.imageops import auto_polarity, polarity_at_tip, to_gray

    rng = np.random.default_rng(5)
    image = (rng.random((120, 200, 3)) * 60 + 150).astype(np.uint8)  # a light, noisy board
    image[60:63, 40:160] = 30  # a dark thread; its tip at (40, 61)
    image[20:23, 100:180] = 250  # a bright one elsewhere, its tip at (100, 21)
    for tip in ((40.0, 61.0), (100.0, 21.0), (2.0, 1.0), (199.0, 119.0), (-50.0, 400.0)):
        tip = np.array(tip)
        assert polarity_at_tip(image, tip) == auto_polarity(to_gray(image), tip)
    assert polarity_at_tip(image, np.array([40.0, 61.0])) == "dark"
    assert polarity_at_tip(image, np.array([100.0, 21.0])) == "bright"


def test_to_float_scales_by_dtype_and_keeps_the_channels():
    from suturekit.framework.imageops import to_float

    assert to_float(np.full((2, 3, 3), 255, np.uint8)).max() == 1.0
    assert to_float(np.full((2, 3), 65535, np.uint16)).min() == 1.0
    floats = np.linspace(0, 1, 12).reshape(2, 2, 3)
    out = to_float(floats)
    assert out.dtype == np.float32 and out.shape == (2, 2, 3)
    np.testing.assert_allclose(out, floats, atol=1e-7)


@pytest.mark.parametrize("shape", [(16, 16), (4, 64, 3), (4, 64, 4), (4, 64, 1)])
def test_unit_colour_is_to_float_bit_for_bit_on_every_8_bit_level(shape):
    from suturekit.framework.imageops import to_float, unit_colour

    levels = np.resize(np.arange(256, dtype=np.uint8), shape)  # every level, in every channel
    out = unit_colour(levels)
    assert out.dtype == np.float32 and out.shape == levels.shape
    assert np.array_equal(out, to_float(levels))
    bgra = np.resize(np.arange(256, dtype=np.uint8)[::-1], (8, 32, 4))
    view = bgra[:, :, :3]  # not contiguous, as the contrast grey passes a BGRA image's colour
    assert np.array_equal(unit_colour(view), to_float(view))


def test_unit_colour_converts_other_dtypes_as_to_float_does():
    from suturekit.framework.imageops import to_float, unit_colour

    words = np.array([[0, 257, 65535]], np.uint16)
    assert np.array_equal(unit_colour(words), to_float(words))
    assert unit_colour(words)[0, 2] == 1.0


def _segment(shape, start, end, width):
    """A float mask of a straight stroke (anti-aliased by a small blur)."""
    canvas = np.zeros(shape, np.uint8)
    cv2.line(canvas, tuple(int(v) for v in start), tuple(int(v) for v in end), 255, width, cv2.LINE_AA)
    return canvas.astype(np.float32) / 255.0


def test_tip_line_score_prefers_a_line_ending_at_the_tip():
    from suturekit.framework.imageops import tip_line_score

    shape, tip = (80, 80), np.array([40.0, 40.0])
    ending = 0.2 + 0.5 * _segment(shape, (40, 40), (75, 52), 3)  # a line that starts at the tip
    passing = 0.2 + 0.5 * _segment(shape, (5, 28), (75, 52), 3)  # the same line carrying on through it
    blob = np.full(shape, 0.2, np.float32)
    cv2.circle(blob, (44, 40), 12, 0.7, -1)  # a highlight covering the tip
    flat = np.full(shape, 0.2, np.float32)
    end_score = tip_line_score(ending, tip)
    assert end_score > 0.2
    assert tip_line_score(passing, tip) < 0.25 * end_score
    assert tip_line_score(blob, tip) < 0.25 * end_score
    assert tip_line_score(flat, tip) == pytest.approx(0.0, abs=1e-6)
    assert tip_line_score(1.0 - ending, tip) < 0.25 * end_score  # the dark side of a bright line
    assert tip_line_score(ending, np.array([-100.0, 40.0])) == 0.0  # the tip off the image


def _highlighted_tip_scene():
    """Pink tissue, a dark blue-grey thread ending at (60, 60) and a white highlight streak
    across its tip, brighter against the tissue than the thread is darker (so the disc's
    farthest colour from the background is the highlight's)."""
    height, width = 120, 160
    image = np.empty((height, width, 3), np.float32)
    image[:] = (0.60, 0.63, 0.99)  # BGR pink
    thread = _segment((height, width), (60, 60), (150, 110), 3)[..., None]
    image = image * (1 - thread) + np.array([0.38, 0.45, 0.58], np.float32) * thread
    streak = np.zeros((height, width), np.float32)
    cv2.ellipse(streak, (66, 60), (14, 4), 75.0, 0, 360, 1.0, -1)
    streak = cv2.GaussianBlur(streak, (0, 0), 1.0)[..., None]
    image = image * (1 - streak) + np.array([0.95, 0.97, 0.98], np.float32) * streak
    return (np.clip(image, 0, 1) * 255).round().astype(np.uint8), np.array([60.0, 60.0])


def test_contrast_gray_takes_the_threads_colour_not_a_highlight_at_the_tip():
    from suturekit.framework import imageops

    image, tip = _highlighted_tip_scene()
    gray, polarity, _ = imageops.contrast_gray(image, tip, return_level=True)
    assert polarity == "bright"
    on_thread = gray[85, 110]  # on the thread, far from the streak (the line passes (110, 85.8))
    background = gray[20, 120]
    highlight = gray[50, 63]  # inside the streak, off the thread
    assert on_thread > background + 0.05  # the thread is the bright side
    assert highlight <= background + 0.02  # the highlight is not
    # without the check the highlight's colour is taken (the case the check is for)
    ratio = imageops.TIP_LINE_SWITCH_RATIO
    try:
        imageops.TIP_LINE_SWITCH_RATIO = float("inf")
        unchecked, _, _ = imageops.contrast_gray(image, tip, return_level=True)
    finally:
        imageops.TIP_LINE_SWITCH_RATIO = ratio
    assert unchecked[50, 63] > unchecked[20, 120] + 0.05


def test_contrast_gray_finds_the_thread_leaving_a_highlight_round_its_tip():
    # the tip lies inside a white highlight (drawn over the thread): the disc round the tip shows
    # no thread at all, the thread's colour shows only where it leaves the highlight (the ring)
    from suturekit.framework import imageops

    height, width = 120, 160
    image = np.empty((height, width, 3), np.float32)
    image[:] = (0.42, 0.41, 0.99)  # BGR red tissue
    thread = _segment((height, width), (60, 60), (150, 110), 3)[..., None]
    image = image * (1 - thread) + np.array([0.30, 0.33, 0.40], np.float32) * thread
    blob = np.zeros((height, width), np.float32)
    cv2.circle(blob, (60, 60), 8, 1.0, -1)
    blob = cv2.GaussianBlur(blob, (0, 0), 1.5)[..., None]
    image = image * (1 - blob) + np.array([0.94, 0.98, 0.99], np.float32) * blob
    image = (np.clip(image, 0, 1) * 255).round().astype(np.uint8)
    gray, polarity = imageops.contrast_gray(image, np.array([60.0, 60.0]))
    assert polarity == "bright"
    assert gray[85, 110] > gray[20, 120] + 0.05  # the thread, far from the highlight, is the bright side
    assert gray[60, 60] <= gray[20, 120] + 0.02  # the highlight is not


def test_highlight_mask_finds_clipped_pixels_in_every_channel():
    from suturekit.framework.imageops import highlight_mask

    image = np.full((40, 60, 3), 180, np.uint8)
    image[5:15, 5:15] = 255  # a clipped highlight, 100 px
    image[5:15, 30:40] = 240  # bright, not clipped
    image[25:35, 5:15, 0] = 255  # one channel clipped: a saturated colour, not glare
    image[30, 50] = 255  # a lone clipped pixel
    mask = highlight_mask(image, grow_px=0)
    assert mask[5:15, 5:15].all() and mask[30, 50]
    assert mask.sum() == 101
    assert not highlight_mask(image, min_area_px=4, grow_px=0)[30, 50]
    grown = highlight_mask(image, min_area_px=4, grow_px=2)
    assert grown[3:17, 3:17].all() and not grown[2, 2] and grown.sum() == 14 * 14
    # the same on 16-bit, float and grey images (full scale 65535, 1, and one channel)
    assert np.array_equal(highlight_mask(image.astype(np.uint16) * 257, grow_px=0), mask)
    assert np.array_equal(highlight_mask(image / 255.0, grow_px=0), mask)
    assert highlight_mask(image[..., 1], grow_px=0).sum() == 101



@pytest.mark.parametrize("channels", [None, 3])
def test_sample_cubic_window_samples_as_the_whole_image_does(channels):
    rng = np.random.default_rng(5)
    shape = (60, 90) if channels is None else (60, 90, channels)
    image = (rng.random(shape) * 255).astype(np.uint8)
    inside = rng.uniform([10, 10], [50, 40], size=(7, 5, 2))
    at_edge = np.array([[[-2.5, 3.0], [88.7, 59.4], [95.0, 70.0]]])  # on and past the image's edges
    whole = image.astype(np.float32)
    for points in (inside, at_edge):
        got = sample_cubic_window(image, points)
        want = sample_cubic(whole, points).reshape(points.shape[:-1] + (1 if channels is None else channels,))
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-5 * 255)  # float32 positions, shifted
    scaled = sample_cubic_window(image, inside, convert=to_float)
    np.testing.assert_allclose(scaled, sample_cubic_window(image, inside) / 255.0, rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_unit_float_is_nan_to_num_then_clip(dtype):
    """NaN 0, +inf 1, -inf 0, the rest clipped to [0, 1], float32: what np.nan_to_num and a clip
    give, for every value (to_gray and the detector's input take their float images through it)."""
    rng = np.random.default_rng(3)
    x = rng.normal(0.5, 0.7, (60, 80, 3)).astype(dtype)
    for value, count in ((np.nan, 200), (np.inf, 100), (-np.inf, 100)):
        x.flat[rng.choice(x.size, count, replace=False)] = value
    expected = np.clip(np.nan_to_num(x.astype(np.float32), nan=0.0, posinf=1.0, neginf=0.0), 0.0, 1.0)
    out = unit_float(x)
    assert out.dtype == np.float32 and np.array_equal(out, expected)
    assert out is not x and np.isnan(x).any()  # a copy: the input keeps its NaNs
    assert np.array_equal(to_gray(x[:, :, 0]), expected[:, :, 0])


def test_pale_mask_finds_fat_not_a_pale_thread():
    """A cream patch on red tissue is pale, crossed by a dark thread it stays whole; a grey thread
    on the red (as pale, but narrow) and a small fleck are not patches; a grey image has none."""
    import cv2
    from suturekit.framework.imageops import pale_mask

    image = np.zeros((100, 160, 3), np.uint8)
    image[:] = (45, 45, 120)
    image[20:61, 40:81] = (125, 134, 150)  # the fat, 41 x 41
    image[80:86, 120:126] = (125, 134, 150)  # a fleck, 6 x 6
    cv2.line(image, (0, 40), (159, 40), (30, 30, 40), 4)  # a black thread across the fat
    cv2.line(image, (0, 10), (159, 10), (130, 136, 140), 4)  # a grey thread on the red
    mask = pale_mask(image, min_area_px=500, grow_px=0)
    assert mask[22:59, 42:79].mean() > 0.98 and mask[36:45, 46:75].all()  # the fat, the thread's crossing included (but for its notches at the rim)
    assert not mask[:, :36].any() and not mask[:, 85:].any()  # the grey thread and the fleck are no patch
    assert not mask[70:, :].any()
    assert not pale_mask(image[..., 1]).any()
    grown = pale_mask(image, min_area_px=500, grow_px=2)
    assert grown[18, 60] and not mask[18, 60]
