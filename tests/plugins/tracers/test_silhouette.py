"""A centreline on one rim of a thread lit from one side is moved to the middle of the thread's
silhouette (`_silhouette`), and left alone where no silhouette can be read."""
from __future__ import annotations

import numpy as np
import pytest
from scipy.ndimage import gaussian_filter
from suturekit.plugins.tracers._silhouette import centre_on_silhouette, silhouette_offsets

GROUND = np.array([0.75, 0.45, 0.45])  # pink tissue (RGB, 0-1)
THREAD = np.array([0.35, 0.25, 0.55])  # violet


def _image(centre_y: float = 50.0, width: float = 8.0, bend: float = 0.0, shade: float = 0.6) -> np.ndarray:
    """A thread ``width`` px wide along x, its axis at ``centre_y`` (plus ``bend`` * a sine),
    its lower half darkened by ``shade`` (lit from above), on a uniform ground; blurred a little."""
    height, width_px = 100, 240
    yy, xx = np.mgrid[0:height, 0:width_px].astype(np.float64)
    axis = centre_y + bend * np.sin(xx / 40.0)
    across = yy - axis
    cover = np.clip(width / 2 + 0.5 - np.abs(across), 0.0, 1.0)[..., None]  # anti-aliased edges
    lower = np.clip(across + 0.5, 0.0, 1.0)[..., None]  # share of the pixel below the axis
    colour = THREAD * (1.0 - lower) + THREAD * shade * lower
    image = GROUND * (1.0 - cover) + colour * cover
    return np.stack([gaussian_filter(image[..., c], 0.8) for c in range(3)], axis=-1).astype(np.float32)


def _line(y: float, bend: float = 0.0) -> np.ndarray:
    x = np.arange(20.0, 220.0, 1.0)
    return np.column_stack([x, y + bend * np.sin(x / 40.0)])


@pytest.mark.parametrize("bend", [0.0, 6.0])
def test_a_centreline_on_the_dark_rim_moves_to_the_thread_s_axis(bend):
    image = _image(bend=bend)
    line = _line(52.5, bend)  # 2.5 px towards the shaded rim, where a dark-line ridge would lie
    moved = centre_on_silhouette(image, line)
    axis = 50.0 + bend * np.sin(moved[:, 0] / 40.0)
    inner = slice(15, -15)
    assert np.abs(moved[inner, 1] - axis[inner]).max() < 0.3
    assert np.abs(line[inner, 1] - (50.0 + bend * np.sin(line[inner, 0] / 40.0))).min() > 2.0  # it was off


def test_a_centred_line_stays_centred():
    image = _image(shade=1.0)
    line = _line(50.0)
    offsets, _ = silhouette_offsets(image, line)
    assert np.abs(offsets).max() < 0.1


def test_no_silhouette_no_move():
    flat = np.broadcast_to(GROUND, (100, 240, 3)).astype(np.float32).copy()
    line = _line(50.0)
    np.testing.assert_array_equal(centre_on_silhouette(flat, line), line)


def test_an_anchored_tip_stays_and_the_move_grows_along_the_thread():
    image = _image()
    line = _line(52.5)
    moved = centre_on_silhouette(image, line, anchor_px=10.0)
    np.testing.assert_allclose(moved[0], line[0])
    shift = np.abs(moved[:, 1] - line[:, 1])
    assert shift[5] == pytest.approx(0.5 * shift[10], rel=0.1)
    assert shift[30] > 2.0


def test_a_grey_image_is_read_as_one_channel():
    image = _image().mean(axis=2)
    moved = centre_on_silhouette(image, _line(52.5))
    # in grey the lit half stands out less than the shaded one, so its edge is found a little in
    assert np.abs(moved[15:-15, 1] - 50.0).max() < 1.0


def test_a_reach_too_short_for_ground_and_edges_is_refused():
    from pydantic import ValidationError
    from suturekit.plugins.tracers._common import TracerParams

    with pytest.raises(ValidationError, match="silhouette_reach_px"):
        TracerParams(silhouette_reach_px=5.0)
    assert TracerParams(silhouette_reach_px=8.0).silhouette_reach_px == 8.0
