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


def StageContextLog(logged: list):
    """A stage context whose logs land in ``logged`` as (name, value)."""
    from suturekit.framework.plugin import StageContext

    return StageContext(stage="enhance", view=None, rng=np.random.default_rng(0),
                        _logger=lambda name, value, view=None: logged.append((name, value)))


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


# ---------------------------------------------------- a tip on another ground in one view
PINK, BROWN, VIOLET = (115, 122, 209), (57, 61, 93), (130, 60, 120)  # BGR, after 9201 0041-porcine-bright


def _two_grounds(tip_on_brown: bool):
    """A violet thread along row 60 from x 20 to 150; pink tissue, and in the view whose tip lies
    on it a dark cavity from x 120 on. The tip is the thread's right end (x 150)."""
    img = np.zeros((120, 170, 3), np.uint8)
    img[:] = PINK
    if tip_on_brown:
        img[:, 120:] = BROWN
    cv2.line(img, (20, 60), (150, 60), VIOLET, 3, lineType=cv2.LINE_AA)
    rng = np.random.default_rng(1)
    return np.clip(img + rng.normal(0, 1.5, img.shape), 0, 255).astype(np.uint8), np.array([150.0, 60.0])


def test_both_grounds_grey_keeps_the_thread_above_each_ground():
    from suturekit.framework.imageops import both_grounds_gray, tip_colours

    img, tip = _two_grounds(tip_on_brown=True)
    other, _ = _two_grounds(tip_on_brown=False)
    own = tip_colours(img, tip)
    grounds = [own.background, tip_colours(other, tip).background]
    gray, _ = contrast_gray(img, tip, colours=own)  # brighter than the cavity, darker than the tissue
    assert gray[60, 135] > gray[30, 135] + 0.05 and gray[60, 60] < gray[30, 60] - 0.05
    both, polarity, level = both_grounds_gray(own.colour, own.thread, grounds)
    assert polarity == "bright" and 0.0 <= both.min() and both.max() <= 1.0
    for x in (40, 60, 100, 130, 140):  # on the tissue and on the cavity
        assert both[60, x] > both[30, x] + 0.05, x
    assert abs(level - float(np.median(both[60, 30:110]))) < 0.05


def test_both_grounds_grey_with_one_ground_is_the_contrast_grey_shifted():
    from suturekit.framework.imageops import both_grounds_gray, tip_colours

    img, tip = _scene((200, 40, 60), (40, 45, 111))
    found = tip_colours(img, tip)
    gray, _ = contrast_gray(img, tip, colours=found)
    both, _, _ = both_grounds_gray(found.colour, found.thread, [found.background, found.background])
    inside = (both > 0.001) & (both < 0.999) & (gray > 0.001) & (gray < 0.999)
    assert inside.mean() > 0.9
    shift = both[inside] - gray[inside]
    assert np.ptp(shift) < 1e-4
    assert both_grounds_gray(found.colour, found.thread, [found.thread]) is None  # the ground's own colour


@pytest.mark.parametrize("grounds", ["own", "both"])
def test_filter_reconcile_shows_the_thread_against_both_views_grounds(grounds):
    img, tip = _two_grounds(tip_on_brown=True)
    other, _ = _two_grounds(tip_on_brown=False)
    frangi = Frangi(Frangi.Params(polarity="auto", grey="contrast", stereo_grounds=grounds))
    views = {"left": other, "right": img}
    outputs = {v: frangi.run({"image": views[v], "tip": tip}, _view(v)) for v in views}
    mended = frangi.reconcile(outputs, _view(None))
    response = mended["right"]["response"]
    on_tissue = float(np.median(response[59:62, 40:100].max(axis=0)))
    if grounds == "own":  # the thread changes polarity at the cavity's rim
        assert on_tissue < 0.2
    else:
        assert on_tissue > 0.5 and float(np.median(mended["left"]["response"][59:62, 40:100].max(axis=0))) > 0.5
        assert mended["left"]["black_likeness"] == pytest.approx(mended["right"]["black_likeness"])


def test_distinct_grounds_needs_grounds_that_differ_and_a_thread_off_their_blends():
    from suturekit.framework.imageops import distinct_grounds

    pink, brown, white = (np.array(c, np.float64) / 255 for c in (PINK, BROWN, (238, 238, 253)))
    violet = np.array(VIOLET, np.float64) / 255
    assert distinct_grounds(violet, [pink, brown])
    assert not distinct_grounds(violet, [pink, pink * 0.97])  # one ground, read twice
    pale = 0.6 * white + 0.4 * pink + np.array([0.0, 0.0, 0.02])  # a pale thread between glare and tissue
    assert not distinct_grounds(pale, [white, pink])


# ---------------------------------------------- a tip on a patch of another ground than the thread's
PALE, RED, GREY = (107, 117, 130), (40, 50, 150), (48, 54, 64)  # BGR, after 9400 0166-porcine-dim


def _tip_on_patch(thread=GREY, patch=PALE, ground=RED):
    """A thread along row 60 from x 20 to 180 over ``ground``, its tip (x 180) on a ``patch`` from
    x 150 on: in the grey of the thread against the patch the ground reads close to the thread."""
    img = np.zeros((120, 200, 3), np.uint8)
    img[:] = ground
    img[:, 150:] = patch
    cv2.line(img, (20, 60), (180, 60), thread, 3, lineType=cv2.LINE_AA)
    rng = np.random.default_rng(2)
    return np.clip(img + rng.normal(0, 1.5, img.shape), 0, 255).astype(np.uint8), np.array([180.0, 60.0])


def _on_ground(response):
    return float(np.median(response[58:63, 40:130].max(axis=0)))


def test_thread_grounds_show_the_thread_against_the_ground_it_runs_over():
    img, tip = _tip_on_patch()
    logged = []
    ctx = StageContextLog(logged)
    for thread_grounds in (False, True):
        frangi = Frangi(Frangi.Params(polarity="auto", grey="contrast", thread_grounds=thread_grounds))
        outputs = {v: frangi.run({"image": img, "tip": tip}, _view(v)) for v in ("left", "right")}
        mended = frangi.reconcile({v: dict(o) for v, o in outputs.items()}, ctx)
        if not thread_grounds:
            assert all(mended[v]["response"] is outputs[v]["response"] for v in outputs)  # agreeing views: unchanged
            before = _on_ground(outputs["left"]["response"])
            continue
        after = [_on_ground(mended[v]["response"]) for v in ("left", "right")]
        assert min(after) > 2 * before and min(after) > 0.3, (before, after)
        assert float(np.median(mended["left"]["response"][58:63, 155:175].max(axis=0))) > 0.3  # and still on the patch
    (name, ground), = [(n, v) for n, v in logged if n == "thread_ground"]
    assert np.allclose(ground, np.array(RED) / 255, atol=0.03)


def test_thread_grounds_leave_a_thread_on_its_tips_ground_alone():
    img, tip = _tip_on_patch(patch=RED)  # the thread runs over its tip's own ground
    frangi = Frangi(Frangi.Params(polarity="auto", grey="contrast", thread_grounds=True))
    outputs = {v: frangi.run({"image": img, "tip": tip}, _view(v)) for v in ("left", "right")}
    mended = frangi.reconcile({v: dict(o) for v, o in outputs.items()}, _view(None))
    assert all(mended[v]["response"] is outputs[v]["response"] for v in outputs)


def test_ground_beside_reads_the_band_round_the_component_at_the_tip():
    from suturekit.framework.imageops import ground_beside, unit_colour

    img, tip = _tip_on_patch()
    colour = unit_colour(img)
    mask = np.zeros(img.shape[:2], bool)
    mask[59:62, 20:181] = True  # the thread's mask: most of it over the red ground
    mask[10:14, 30:60] = True  # a clutter stroke on the patch's colour elsewhere: another component
    beside = ground_beside([(colour, mask, tip, None), (colour, mask, tip, None)])
    assert np.allclose(beside, np.array(RED) / 255, atol=0.02)
    assert ground_beside([(colour, np.zeros_like(mask), tip, None)]) is None  # no component at the tip
    valid = np.zeros_like(mask)
    assert ground_beside([(colour, mask, tip, valid)]) is None  # no band pixel inside the picture


def test_beside_is_another_ground_gates():
    from suturekit.framework.imageops import TipColours, beside_is_another_ground

    pale, red, grey = (np.array(c, np.float64) / 255 for c in (PALE, RED, GREY))
    colour = np.zeros((2, 2, 3), np.float32)

    def found(thread, left_ground, right_ground=None):
        right_ground = left_ground if right_ground is None else right_ground
        return {"left": TipColours(colour, thread, left_ground), "right": TipColours(colour, thread, right_ground)}

    def applies(f, beside):
        threads = {v: f[v].thread for v in f}
        return beside_is_another_ground(f, threads, {v: [f[v].background] for v in f}, beside)

    assert applies(found(grey, pale), red)
    assert not applies(found(grey, pale), None)
    assert not applies(found(grey, pale), pale * 0.98)  # the tip's own ground, read again
    faint = pale - 0.25 * (pale - grey)  # too near its tip's ground for a sure direction
    assert np.linalg.norm(faint - pale) < 0.3 and not applies(found(faint, pale), red)
    assert not applies(found(grey, pale, pale + 0.12), red)  # the views read different grounds at their tips
    assert applies(found(grey, pale, pale + 0.05), red)


def test_component_at_is_the_labelled_component_most_pixels_near_the_point_belong_to():
    from suturekit.framework.imageops import component_at

    rng = np.random.default_rng(3)
    compared = 0
    for _ in range(300):
        mask = rng.random((40, 50)) < rng.uniform(0.2, 0.6)
        point = rng.uniform(0, 1, 2) * [49, 39]
        x, y = (int(round(float(c))) for c in point)
        count, labels = cv2.connectedComponents(mask.astype(np.uint8), connectivity=8)
        near = labels[max(0, y - 4):y + 5, max(0, x - 4):x + 5]
        near = near[near > 0]
        found = component_at(mask, point)
        if not near.size:
            assert found is None
            continue
        counts = np.bincount(near)
        if np.count_nonzero(counts == counts.max()) > 1:
            continue  # a tie: which one wins is the first pixel's order, not a labelling's
        pixels, left, top = found
        ys, xs = np.nonzero(labels == counts.argmax())
        assert (left, top) == (xs.min(), ys.min())
        assert np.array_equal(pixels, labels[top:ys.max() + 1, left:xs.max() + 1] == counts.argmax())
        compared += 1
    assert compared > 200
