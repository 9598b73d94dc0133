"""The colour-contrast grey: a thread that luma hides stands out."""
from __future__ import annotations

import cv2
import numpy as np
import pytest
from pydantic import ValidationError
from suturekit.framework.imageops import contrast_gray, to_gray
from suturekit.plugins.filters.frangi import Frangi


def _scene(thread_bgr, background_bgr):
    img = np.zeros((120, 160, 3), np.uint8)
    img[:] = background_bgr
    cv2.line(img, (30, 60), (140, 60), thread_bgr, 3, lineType=cv2.LINE_AA)
    rng = np.random.default_rng(0)
    img = np.clip(img + rng.normal(0, 2, img.shape), 0, 255).astype(np.uint8)
    return img, np.array([30.0, 60.0])


def test_equal_luma_thread_becomes_visible():
    # blue thread on a red background of the same luma: luma contrast ~0
    img, tip = _scene((200, 40, 60), (40, 45, 111))
    luma = to_gray(img)
    assert abs(float(luma[60, 80]) - float(luma[20, 80])) < 0.03
    gray, polarity = contrast_gray(img, tip)
    assert polarity == "bright" and gray.dtype == np.float32
    assert 0.0 <= gray.min() and gray.max() <= 1.0
    assert float(gray[60, 80]) - float(gray[20, 80]) > 0.3


@pytest.mark.parametrize("thread, background", [((20, 20, 20), (200, 200, 200)), ((230, 230, 230), (60, 50, 120))])
def test_dark_and_white_threads_are_bright(thread, background):
    img, tip = _scene(thread, background)
    gray, polarity = contrast_gray(img, tip)
    assert polarity == "bright" and float(gray[60, 80]) > float(gray[20, 80]) + 0.2


def test_fallbacks():
    img, tip = _scene((20, 20, 20), (200, 200, 200))
    grey = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
    g, pol = contrast_gray(grey, tip)
    assert pol == "dark" and np.allclose(g, to_gray(grey))
    g, pol = contrast_gray(img, None)
    assert pol == "dark"
    flat = np.full((50, 50, 3), 90, np.uint8)
    g, pol = contrast_gray(flat, np.array([25.0, 25.0]))
    assert np.allclose(g, to_gray(flat))


def test_filter_plugin_uses_it_and_validates():
    img, tip = _scene((200, 40, 60), (40, 45, 111))
    out_luma = Frangi(Frangi.Params(polarity="auto")).run({"image": img, "tip": tip}, ctx=None)
    out = Frangi(Frangi.Params(polarity="auto", grey="contrast")).run({"image": img, "tip": tip}, ctx=None)
    assert out["response"][60, 80] > 0.5 > out_luma["response"][60, 80]
    with pytest.raises(ValidationError, match="set polarity = 'auto'"):
        Frangi.Params(grey="contrast", polarity="dark")


# ------------------------------------------------------------------ the two views' thread colour
def _view(ctx_view):
    from suturekit.framework.plugin import StageContext

    return StageContext(stage="enhance", view=ctx_view, rng=np.random.default_rng(0))


def test_stereo_thread_colour_keeps_agreeing_views_and_picks_the_line_where_they_disagree():
    from suturekit.framework.imageops import TipColours, stereo_thread_colour, tip_colours, unit_colour

    img, tip = _scene((200, 40, 60), (40, 45, 111))  # a blue thread on red, both views alike
    found = {v: tip_colours(img, tip) for v in ("left", "right")}
    tips = {"left": tip, "right": tip}
    assert stereo_thread_colour(found, tips) is None  # one reading in both views
    # the right view read a dark crease's colour at its tip: opposite direction from the background
    right = found["right"]
    crease = right.background - (found["left"].thread - right.background) * 0.5
    wrong = {"left": found["left"], "right": TipColours(right.colour, np.clip(crease, 0, 1), right.background)}
    chosen = stereo_thread_colour(wrong, tips)
    assert chosen is not None and np.array_equal(chosen, found["left"].thread)  # the colour that shows the line
    wrong_left = {"left": TipColours(found["left"].colour, np.clip(crease, 0, 1), found["left"].background), "right": right}
    assert np.array_equal(stereo_thread_colour(wrong_left, tips), right.thread)  # whichever view read it
    assert unit_colour(img).shape == img.shape


def test_filter_reconcile_filters_again_the_view_that_read_another_colour():
    from suturekit.framework.imageops import TipColours

    img, tip = _scene((200, 40, 60), (40, 45, 111))
    frangi = Frangi(Frangi.Params(polarity="auto", grey="contrast"))
    assert frangi.reconciles and not Frangi(Frangi.Params(polarity="auto")).reconciles
    assert not Frangi(Frangi.Params(polarity="auto", grey="contrast", stereo_colour=False)).reconciles
    outputs = {v: frangi.run({"image": img, "tip": tip}, _view(v)) for v in ("left", "right")}
    same = frangi.reconcile({v: dict(o) for v, o in outputs.items()}, _view(None))
    assert all(same[v]["response"] is outputs[v]["response"] for v in outputs)  # agreeing views: unchanged
    assert not frangi.__dict__.get("_seen")  # nothing kept after the pair
    # the right view read a crease (darker than its background, not the blue thread) at the tip
    outputs = {v: frangi.run({"image": img, "tip": tip}, _view(v)) for v in ("left", "right")}
    image, t, valid, box, read = frangi._seen["right"]
    crease = np.clip(read.background - (read.thread - read.background) * 0.5, 0, 1)
    frangi._seen["right"] = (image, t, valid, box, TipColours(read.colour, crease, read.background))
    wrong = frangi._filter(image, t, valid, box, lambda name, value: None, thread=crease)
    assert wrong["response"][60, 80] < 0.2  # with the crease's colour the thread is lost
    mended = frangi.reconcile(outputs, _view(None))
    assert mended["left"]["response"] is outputs["left"]["response"]
    assert mended["right"]["response"][60, 80] > 0.5 and np.allclose(mended["right"]["response"], outputs["left"]["response"])
