"""The filter contract, checked on every filter plugin: shapes, dtypes, range, types of run()."""

from __future__ import annotations

import importlib

import numpy as np
import pytest
from helpers.filter_images import line_image
from suturekit.framework import types
from suturekit.framework.plugin import Filter, StageContext
from suturekit.plugins.filters.frangi import Frangi
from suturekit.plugins.filters.sato import Sato

# The package re-exports the functions under the modules' names, so reach the modules this way
# (as the registry does).
frangi_module = importlib.import_module("suturekit.plugins.filters.frangi")
sato_module = importlib.import_module("suturekit.plugins.filters.sato")
FILTERS = [Frangi, Sato]


def context() -> StageContext:
    return StageContext(stage="enhance", view="left", rng=np.random.default_rng(0))


def noisy_image(shape=(48, 64), seed=0) -> np.ndarray:
    return np.random.default_rng(seed).random(shape).astype(np.float32)


@pytest.fixture(params=FILTERS, ids=lambda cls: cls.name)
def plugin(request) -> Filter:
    return request.param()


@pytest.mark.parametrize("shape", [(48, 64), (3, 3), (1, 1), (1, 17), (17, 1)])
def test_enhance_shape_dtype_range(plugin, shape):
    gray = noisy_image(shape)
    for polarity in ("dark", "bright"):
        response, scale = plugin.enhance(gray, polarity)
        assert response.shape == scale.shape == shape
        assert response.dtype == np.float32 and scale.dtype == np.float32
        assert np.isfinite(response).all() and np.isfinite(scale).all()
        assert response.min() >= 0.0 and response.max() <= 1.0
        assert set(np.unique(scale)) <= {0.0, *plugin.params.sigmas}


@pytest.mark.parametrize("value", [0.0, 0.5, 1.0])
def test_constant_image_has_no_response(plugin, value):
    gray = np.full((20, 30), value, np.float32)
    response, scale = plugin.enhance(gray, "dark")
    assert np.isfinite(response).all()
    assert np.abs(response).max() < 1e-6
    assert np.isfinite(scale).all()


def test_response_marks_the_thread(plugin):
    image = line_image(4.0, centre=40.0)
    response, scale = plugin.enhance(image, "dark")
    on_thread, off_thread = response[32, 40], response[32, 10]
    assert on_thread > 0.1 and off_thread < 1e-3
    assert scale[32, 40] == 2.0  # the scale matching a 4 px wide bar (σ = w / 2)


@pytest.mark.parametrize(
    "image",
    [
        np.full((32, 48), 128, np.uint8),
        (noisy_image((32, 48)) * 65535).astype(np.uint16),
        (noisy_image((32, 48, 3)) * 255).astype(np.uint8),
        noisy_image((32, 48, 4)),
        noisy_image((32, 48)).astype(np.float64),
    ],
    ids=["uint8", "uint16", "bgr8", "bgra-float", "float64"],
)
def test_run_outputs_have_the_declared_types(plugin, image):
    outputs = plugin.run({"image": image}, context())
    assert set(outputs) == set(plugin.outputs)
    for name, output in plugin.outputs.items():
        assert output.type.check(outputs[name]) is None, name
    assert outputs["response"].shape == image.shape[:2]
    assert types.MASK.check(outputs["mask"]) is None
    np.testing.assert_array_equal(outputs["mask"], outputs["response"] > plugin.params.threshold)
    potential = outputs["potential"]
    assert potential.dtype == np.float64 and np.isfinite(potential).all() and (potential > 0).all()


def test_run_potential_is_cheapest_on_the_thread(plugin):
    image = (line_image(4.0, centre=40.0) * 255).astype(np.uint8)
    potential = plugin.run({"image": image}, context())["potential"]
    assert potential[32, 40] < potential[32, 10] / 10


def test_auto_polarity_finds_the_thread(plugin):
    cls = type(plugin)
    auto = cls(cls.Params(polarity="auto"))
    dark_line = line_image(4.0, centre=40.0)
    tip = np.array([40.0, 32.0])
    for image, polarity in ((dark_line, "dark"), (1.0 - dark_line, "bright")):
        expected = plugin.enhance(image, polarity)[0]
        for inputs in ({"image": image, "tip": tip}, {"image": image}):
            np.testing.assert_array_equal(auto.run(inputs, context())["response"], expected)


def test_deterministic(plugin):
    gray = noisy_image()
    first, second = plugin.enhance(gray, "dark"), plugin.enhance(gray.copy(), "dark")
    np.testing.assert_array_equal(first[0], second[0])
    np.testing.assert_array_equal(first[1], second[1])


@pytest.mark.parametrize("module, cls", [(frangi_module, Frangi), (sato_module, Sato)])
def test_module_registers_its_plugin(module, cls):
    registered = []
    module.suturekit_register_plugins(registered.append)
    assert registered == [cls]


def test_package_reexports_the_pure_functions():
    from suturekit.plugins import filters

    assert filters.frangi is frangi_module.frangi and filters.sato is sato_module.sato


def glare_over_line() -> tuple[np.ndarray, np.ndarray]:
    """An RGB image of a dark line along row 32 whose middle (columns 30-50) lies under a
    clipped highlight, and that highlight's mask."""
    grey = line_image(3.0, centre=40.0, angle_deg=90.0, shape=(64, 81))  # a horizontal line through row 32
    image = np.repeat((grey * 255).round().astype(np.uint8)[..., None], 3, axis=2)
    yy, xx = np.mgrid[0:64, 0:81]
    glare = (np.abs(xx - 40) <= 10) & (np.abs(yy - 32) <= 12)
    image[glare] = 255
    return image, glare


def test_highlight_bridge_raises_the_response_under_the_glare(plugin):
    image, glare = glare_over_line()
    plain = plugin.run({"image": image}, context())
    assert plain["response"][32, 5:20].min() > 0.1  # the line, outside the glare
    inner = np.zeros_like(glare)
    inner[25:40, 35:46] = True  # the glare's inside, beyond the filters' reach from its rim
    assert plain["response"][inner].max() < 0.01  # nothing under the clipped highlight
    bridged_plugin = type(plugin)(type(plugin).Params(highlight_bridge=0.3, highlight_grow_px=0))
    bridged = bridged_plugin.run({"image": image}, context())
    assert bridged["response"].dtype == np.float32
    assert np.all(bridged["response"][glare] >= 0.3) and bridged["mask"][glare].all()
    np.testing.assert_array_equal(bridged["response"][~glare], plain["response"][~glare])
    assert np.all(bridged["potential"][inner] < plain["potential"][inner] / 100)  # the front can cross it


def test_a_trace_bridges_a_highlight_over_the_thread():
    """The line of `glare_over_line` traced from its left end (Frangi, MFMM, front-back): without
    the bridge the trace ends at the glare, with it the trace crosses and reaches the far end."""
    from suturekit.plugins.solvers.mfmm import MFMM
    from suturekit.plugins.tracers.front_back import FrontBack

    image, _ = glare_over_line()
    tip = np.array([4.0, 32.0])
    ends = {}
    for bridge in (0.0, 0.3):
        enhanced = Frangi(Frangi.Params(highlight_bridge=bridge)).run({"image": image, "tip": tip}, context())
        time = MFMM().run({"potential": enhanced["potential"], "source": tip, "mask": enhanced["mask"]}, context())["time"]
        trace = FrontBack().run({"time": time, "response": enhanced["response"], "mask": enhanced["mask"], "tip": tip}, context())
        ends[bridge] = trace["end"]
    assert ends[0.0][0] < 32.0
    assert ends[0.3][0] > 70.0 and abs(ends[0.3][1] - 32.0) < 2.0


@pytest.mark.parametrize("cls", [Frangi])  # (Sato's response is the line's contrast, here about the bridge's level)
def test_highlight_dark_shows_a_coloured_thread_that_crosses_the_glare(cls):
    """A teal thread on pink tissue along row 32, crossing a clipped band (columns 30-50) where it
    is lighter (as 9201 0034-porcine-bright): in the contrast grey from its tip its colour
    direction all but loses it against the white, in luma it is the dark line there."""
    import cv2

    image = np.zeros((64, 81, 3), np.uint8)
    image[:] = (115, 122, 209)
    image[:, 30:51] = 255
    cv2.line(image, (0, 32), (29, 32), (138, 163, 164), 5)
    cv2.line(image, (51, 32), (80, 32), (138, 163, 164), 5)
    cv2.line(image, (30, 32), (50, 32), (160, 185, 170), 5)
    tip = np.array([4.0, 32.0])
    params = dict(polarity="auto", grey="contrast", highlight_bridge=0.3, highlight_grow_px=4)
    plain = cls(cls.Params(**params)).run({"image": image, "tip": tip}, context())
    under = cls(cls.Params(**params, highlight_dark=True)).run({"image": image, "tip": tip}, context())
    assert plain["mask"][32, 36:45].all()  # the glare's grown rim covers the thread
    assert plain["response"][32, 36:45].max() < 0.35  # the bridge's level, no line
    assert under["response"][32, 36:45].min() > 0.5 and under["response"][20, 36:45].max() < 0.35
    glare = under["response"] != plain["response"]
    assert not glare[:, :26].any() and not glare[:, 55:].any()  # only in and at the glare
    small = cls(cls.Params(**params, highlight_dark=True, highlight_dark_min_area_px=2000)).run({"image": image, "tip": tip}, context())
    np.testing.assert_array_equal(small["response"], plain["response"])  # a highlight of 21 x 64 px is below that


def fat_scene() -> tuple[np.ndarray, np.ndarray]:
    """A grey thread along row 40 on red tissue (BGR), crossing a cream fat patch (columns 40-80,
    rows 20-60) where it is darker than the fat (as 4242 0012-porcine-dim): its colour direction
    from the red at its tip points away from the fat's, so in the contrast grey it fades there."""
    import cv2

    image = np.zeros((80, 121, 3), np.uint8)
    image[:] = (45, 45, 120)
    image[20:61, 40:81] = (125, 134, 150)
    cv2.line(image, (0, 40), (120, 40), (100, 104, 108), 4)
    return image, np.array([4.0, 40.0])


@pytest.mark.parametrize("cls", [Frangi])
def test_pale_dark_shows_a_thread_that_crosses_fat(cls):
    image, tip = fat_scene()
    params = dict(polarity="auto", grey="contrast")
    plain = cls(cls.Params(**params)).run({"image": image, "tip": tip}, context())
    pale = cls(cls.Params(**params, pale_dark=True, pale_min_area_px=500)).run({"image": image, "tip": tip}, context())
    assert plain["response"][40, 50:71].max() < 0.2  # lost on the fat
    assert pale["response"][40, 50:71].min() > 0.3  # the dark line there (0.42; its contrast in luma is a third of its contrast on the red)
    assert plain["response"][40, 5:30].min() > 0.5  # the red stretch was seen either way
    changed = pale["response"] != plain["response"]
    assert not changed[:, :36].any() and not changed[:, 85:].any()  # only in and at the patch
    assert pale["response"][30, 50:71].max() < 0.2  # the fat itself is no line
    small = cls(cls.Params(**params, pale_dark=True, pale_min_area_px=3000)).run({"image": image, "tip": tip}, context())
    np.testing.assert_array_equal(small["response"], plain["response"])  # a patch of 41 x 41 px is below that


@pytest.mark.parametrize("cls", [Frangi])
def test_pale_dark_leaves_a_thread_as_light_as_the_fat(cls):
    """A cream thread is no darker than the fat: nothing is raised there."""
    import cv2

    image, tip = fat_scene()
    cv2.line(image, (0, 40), (120, 40), (170, 180, 196), 4)
    params = dict(polarity="auto", grey="contrast")
    plain = cls(cls.Params(**params)).run({"image": image, "tip": tip}, context())
    pale = cls(cls.Params(**params, pale_dark=True)).run({"image": image, "tip": tip}, context())
    np.testing.assert_array_equal(pale["response"], plain["response"])


@pytest.mark.parametrize("cls", [Frangi])
def test_pale_dark_leaves_glare_and_the_patch_under_the_tip(cls):
    """A clipped white patch is glare (the highlight rules' business), not fat: left alone; and so
    is the fat patch the tip lies on (the thread's grey was read against it)."""
    image, tip = fat_scene()
    params = dict(polarity="auto", grey="contrast")
    glare = image.copy()
    glare[20:61, 40:81] = 252
    glare[38:43, 40:81] = (100, 104, 108)  # the thread across it
    plain = cls(cls.Params(**params)).run({"image": glare, "tip": tip}, context())
    pale = cls(cls.Params(**params, pale_dark=True)).run({"image": glare, "tip": tip}, context())
    np.testing.assert_array_equal(pale["response"], plain["response"])
    on_fat = np.array([60.0, 40.0])  # the tip on the patch
    plain = cls(cls.Params(**params)).run({"image": image, "tip": on_fat}, context())
    pale = cls(cls.Params(**params, pale_dark=True)).run({"image": image, "tip": on_fat}, context())
    np.testing.assert_array_equal(pale["response"], plain["response"])
