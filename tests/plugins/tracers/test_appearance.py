"""The appearance cut (`contrast_along`, `appearance_extent`, `appearance_cut`): a path that ran on
past the thread's end along a faint line, whose filter response is as strong as the thread's, is
cut where the image's contrast steps down — in both views together, or not at all."""
from __future__ import annotations

import numpy as np
import pytest
from helpers.tracing import PLUGINS, dense_polyline, grid_arrival, ridge_cost, ridge_response, trace_both_views
from suturekit.plugins.tracers._extent import appearance_extent, appearance_run, contrast_along
from suturekit.plugins.tracers._plugin import cut_at_arc

SHAPE = (60, 160)
BACKGROUND = np.array([150.0, 110.0, 100.0])
THREAD = np.array([40.0, 60.0, 90.0])  # darker and bluer than the tissue


def line(a, b):
    return dense_polyline(np.array([a, b], dtype=np.float64), step=1.0)


def painted(shape, parts, sigma=1.2):
    """An RGB image of the background with each (polyline, strength) part painted in the thread's
    colour, ``strength`` of its full contrast, Gaussian across."""
    image = np.tile(BACKGROUND, shape + (1,))
    for curve, strength in parts:
        weight = strength * ridge_response(shape, curve, sigma)[..., None]
        image = image + weight * (THREAD - BACKGROUND)
    return np.clip(image, 0, 255).astype(np.uint8)


def test_contrast_along_is_the_thread_colour_less_the_background():
    path = line([20.0, 30.0], [140.0, 30.0])
    image = painted(SHAPE, [(path, 1.0)])
    contrast = contrast_along(path, image, halfwidth=1.5)
    assert contrast.shape == (len(path), 3)
    middle = contrast[10:-10]  # the core's mean over ±0.5 px of a Gaussian σ 1.2 px: 0.945 of the peak
    assert np.allclose(middle, 0.945 * (THREAD - BACKGROUND), atol=2.0)
    grey = contrast_along(path, image[..., 0], halfwidth=1.5)
    assert grey.shape == (len(path), 1)
    assert np.allclose(grey[10:-10, 0], 0.945 * (THREAD[0] - BACKGROUND[0]), atol=2.0)


def test_appearance_extent_cuts_a_faint_line_past_the_end():
    thread, faint = line([10.0, 30.0], [100.0, 30.0]), line([100.0, 30.0], [140.0, 30.0])
    path = line([10.0, 30.0], [140.0, 30.0])
    image = painted(SHAPE, [(thread, 1.0), (faint, 0.3)])
    last = appearance_extent(path, image, halfwidth=1.5, level=0.6)
    assert last is not None and abs(path[last, 0] - 100.0) <= 3.0
    assert appearance_extent(path, image, halfwidth=1.5, level=0.0) is None  # off


def test_appearance_extent_keeps_a_whole_thread_a_short_faint_end_and_a_gradual_fade():
    path = line([10.0, 30.0], [140.0, 30.0])
    assert appearance_extent(path, painted(SHAPE, [(path, 1.0)]), halfwidth=1.5) is None
    # the last 4 px faint: shorter than run_px (6), a thread's own fading end
    short = painted(SHAPE, [(line([10.0, 30.0], [136.0, 30.0]), 1.0), (line([136.0, 30.0], [140.0, 30.0]), 0.3)])
    assert appearance_extent(path, short, halfwidth=1.5) is None
    # a thread that fades out over its last 60 px: no step down from the thread's contrast
    image = np.tile(BACKGROUND, SHAPE + (1,))
    for x0 in range(10, 140):
        strength = float(np.clip((140 - x0) / 60.0, 0.2, 1.0))
        piece = line([float(x0), 30.0], [float(x0 + 1), 30.0])
        weight = ridge_response(SHAPE, piece, 1.2)[..., None]
        image = image * (1 - weight) + weight * (BACKGROUND + strength * (THREAD - BACKGROUND))
    assert appearance_extent(path, image.astype(np.uint8), halfwidth=1.5) is None
    assert appearance_extent(path, image.astype(np.uint8), halfwidth=1.5, deep_level=0.0) is None


def fading_then_pale(end_strength: float = 0.75, beyond: float = -0.3):
    """A thread along y = 30 that ends at x = 100, at ``end_strength`` of its contrast over its
    last 20 px, and past it a line of ``beyond`` of it (negative: paler than the tissue) on to
    x = 140: what a trace that ran on over ground of another colour sees."""
    path = line([10.0, 30.0], [140.0, 30.0])
    image = painted(SHAPE, [(line([10.0, 30.0], [80.0, 30.0]), 1.0), (line([80.0, 30.0], [100.0, 30.0]), end_strength),
                            (line([100.0, 30.0], [140.0, 30.0]), beyond)])
    return path, image


def test_a_deep_run_past_the_end_is_cut_without_the_full_contrast_before_it():
    path, image = fading_then_pale()
    # the 20 px before the run are at 0.75 of the thread's contrast, below min_before (0.85)
    assert appearance_extent(path, image, halfwidth=1.5, level=0.6) is None
    last = appearance_extent(path, image, halfwidth=1.5, level=0.6, deep_level=0.0)
    assert last is not None and abs(path[last, 0] - 100.0) <= 4.0
    assert appearance_run(path, image, halfwidth=1.5, level=0.6, deep_level=0.0) == (last, True)
    # a faint line of the thread's own colour past the end is no deep run: still kept
    faint_path, faint = fading_then_pale(beyond=0.3)
    assert appearance_extent(faint_path, faint, halfwidth=1.5, level=0.6, deep_level=0.0) is None
    # a full-contrast stretch before the run: cut either way, not as a deep run
    full_path, full = fading_then_pale(end_strength=1.0, beyond=0.3)
    run = appearance_run(full_path, full, halfwidth=1.5, level=0.6, deep_level=0.0)
    assert run is not None and run[1] is False


EDGE_TISSUE = np.array([120.0, 90.0, 80.0])
# a pale band (fat) whose colour lies 1.4 times the thread's contrast on the other side of the tissue
EDGE_BAND = EDGE_TISSUE - 1.4 * (THREAD - EDGE_TISSUE)
# one whose two-band contrast is also turned off the thread's colour direction (by 47°)
EDGE_BAND_TURNED = EDGE_BAND + 2 * np.array([-22.5, 60.0, 0.0])


def edge_past_the_end(band: np.ndarray = EDGE_BAND):
    """A thread along y = 30 that ends at x = 90, and past it, 3 px aside, the edge of a pale band
    that fills y < 27 for x > 90: a trace run on along y = 30 has tissue on its axis and on one
    side, and the band on the other side only."""
    image = np.tile(EDGE_TISSUE, SHAPE + (1,))
    weight = ridge_response(SHAPE, line([10.0, 30.0], [90.0, 30.0]), 1.2)[..., None]
    image = image + weight * (THREAD - EDGE_TISSUE)
    y, x = np.mgrid[0 : SHAPE[0], 0 : SHAPE[1]]
    image[(x > 90) & (y < 27)] = band
    return np.clip(image, 0, 255).round().astype(np.uint8), line([10.0, 30.0], [150.0, 30.0])


def test_contrast_against_each_side_tells_a_line_from_an_edge():
    path = line([20.0, 30.0], [140.0, 30.0])
    image = painted(SHAPE, [(path, 1.0)])
    sides = contrast_along(path, image, halfwidth=1.5, sides=True)
    assert sides.shape == (len(path), 2, 3)
    # a line stands out from both sides alike, and the two sides' mean is the two bands' contrast
    assert np.allclose(sides[10:-10, 0], sides[10:-10, 1], atol=1.0)
    assert np.allclose(sides.mean(axis=1), contrast_along(path, image, halfwidth=1.5), atol=1e-9)
    image, _ = edge_past_the_end()
    edge = contrast_along(line([100.0, 30.0], [140.0, 30.0]), image, halfwidth=1.5, sides=True)
    # along the edge: no contrast against one side (tissue), all of it against the band's
    assert np.abs(edge[5:-5]).sum(axis=2).min(axis=1).max() < 3.0
    assert np.abs(edge[5:-5]).sum(axis=2).max(axis=1).min() > 100.0


def test_appearance_extent_two_sided_cuts_a_run_along_an_edge():
    image, path = edge_past_the_end()
    typical = contrast_along(path[:70], image, halfwidth=1.5).mean(axis=0)
    two_bands = contrast_along(path[95:135], image, halfwidth=1.5) @ typical / (typical @ typical)
    assert two_bands.min() > 0.6  # the two bands' mean matches the thread's: the cut at 0.6 keeps it
    assert appearance_extent(path, image, halfwidth=1.5, level=0.6) is None
    last = appearance_extent(path, image, halfwidth=1.5, level=0.6, two_sided=True, reference=0.5)
    assert last is not None and abs(path[last, 0] - 90.0) <= 4.0
    # a whole thread on plain tissue is kept with the two-sided contrast as well
    whole = line([10.0, 30.0], [140.0, 30.0])
    assert appearance_extent(whole, painted(SHAPE, [(whole, 1.0)]), halfwidth=1.5, two_sided=True, reference=0.5) is None


def test_a_long_run_past_the_end_needs_the_shorter_reference():
    """Past the end for 60 of 140 px, along an edge whose contrast is off the thread's colour: read
    over the first 80 % of the line, the thread's own contrast is not one colour direction (28 %
    of those points lie past the end) and nothing is cut; over the first half it is, and the run
    is cut."""
    image, path = edge_past_the_end(EDGE_BAND_TURNED)
    assert appearance_extent(path, image, halfwidth=1.5, two_sided=True, reference=0.8) is None
    assert appearance_extent(path, image, halfwidth=1.5, two_sided=True, reference=0.5) is not None
    # or over 80 % with a lower bar for the thread's consistency (72 % of those points are the thread's)
    assert appearance_extent(path, image, halfwidth=1.5, two_sided=True, reference=0.8, min_consistency=0.7) is not None


def test_cut_at_arc_interpolates_the_last_point():
    square = np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 10.0]])
    cut = cut_at_arc(square, 14.0)
    assert np.allclose(cut, [[0.0, 0.0], [10.0, 0.0], [10.0, 4.0]])
    assert np.array_equal(cut_at_arc(square, 25.0), square)
    assert np.array_equal(cut_at_arc(square, 0.0), square[:1])


def _views(faint_in=("left", "right"), disparity=30.0, beyond=0.3, painted_to=None, gap_px=0.0):
    """Both views of a diagonal thread that ends at x = 100 (left view) while its line carries on,
    as faint in the image as ``faint_in`` says (``beyond`` of the thread's contrast; elsewhere as
    strong as the thread), to x = 130; the filter response is as strong along all of it (it
    saturates). ``painted_to``: where each view's thread stops in the image instead (x in the
    left view's frame, by view); ``gap_px``: the faint line starts that far (in x) past it."""
    whole = np.vstack([line([30.0, 10.0], [100.0, 45.0]), line([100.0, 45.0], [130.0, 60.0])[1:]])
    inputs = {}
    for view, shift in (("left", 0.0), ("right", disparity)):
        end = (painted_to or {}).get(view, 100.0)
        thread = line([30.0, 10.0], [end, 10.0 + 0.5 * (end - 30.0)])
        beyond_end = line([end + gap_px, 10.0 + 0.5 * (end + gap_px - 30.0)], [130.0, 60.0])
        t, b, w = thread - [shift, 0.0], beyond_end - [shift, 0.0], whole - [shift, 0.0]
        response = ridge_response((80, 160), dense_polyline(w, 0.1), 1.2)
        tip = t[0].copy()
        time = grid_arrival(ridge_cost(response), (int(tip[0]), int(tip[1])))
        image = painted((80, 160), [(t, 1.0), (b, beyond if view in faint_in else 1.0)])
        inputs[view] = {"time": time, "response": response, "mask": response > 0.2, "tip": tip, "image": image}
    return inputs


@pytest.mark.parametrize("name", PLUGINS)
def test_both_views_are_cut_where_the_image_stops_looking_like_the_thread(name):
    inputs = _views()
    before, after, logged = trace_both_views(name, inputs, appearance_level=0.6)
    for view, shift in (("left", 0.0), ("right", 30.0)):
        assert before[view]["end"][0] + shift > 122.0  # the response carried the trace on
        end = after[view]["end"]
        assert abs(end[0] + shift - 100.0) < 4.0, (view, end)
        assert np.array_equal(after[view]["centerline"][-1], end)
    assert sorted(view for name, _, view in logged if name == "uncut_centerline") == ["left", "right"]
    # off by default
    _, kept, _ = trace_both_views(name, inputs)
    assert all(kept[v]["end"][0] + s > 122.0 for v, s in (("left", 0.0), ("right", 30.0)))


@pytest.mark.parametrize("name", PLUGINS)
def test_a_faint_stretch_in_one_view_only_cuts_neither(name):
    inputs = _views(faint_in=("right",))
    before, after, _ = trace_both_views(name, inputs, appearance_level=0.6)
    for view in ("left", "right"):
        assert np.array_equal(after[view]["centerline"], before[view]["centerline"])


@pytest.mark.parametrize("name", PLUGINS)
def test_deep_runs_in_both_views_may_end_rows_further_apart(name):
    """Past the end a paler line in both views (a deep run), whose step down lies 12 px further
    along the line in the left view than in the right, 6 rows apart: cut with
    appearance_deep_level (each view where its own contrast drops), neither without it (its
    rows 3 apart at most) or with the rows held to 3 px."""
    inputs = _views(beyond=-0.3, painted_to={"left": 100.0, "right": 88.0})
    before, strict, _ = trace_both_views(name, inputs, appearance_level=0.6, appearance_reference=0.5)
    for view in ("left", "right"):
        assert np.array_equal(strict[view]["centerline"], before[view]["centerline"])
    _, deep, _ = trace_both_views(name, inputs, appearance_level=0.6, appearance_reference=0.5, appearance_deep_level=0.0)
    for view, shift, end_x in (("left", 0.0, 100.0), ("right", 30.0, 88.0)):
        assert abs(deep[view]["end"][0] + shift - end_x) < 4.0, (view, deep[view]["end"])
    _, tight, _ = trace_both_views(name, inputs, appearance_level=0.6, appearance_reference=0.5, appearance_deep_level=0.0, appearance_deep_row_px=3.0)
    assert all(np.array_equal(tight[v]["centerline"], before[v]["centerline"]) for v in ("left", "right"))


def stroke_past_the_end(strength: float = 0.75, gap: tuple[float, float] = (120.0, 124.0), swings: int = 0):
    """A thread along y = 30 to x = 120 and, after a gap, a fainter line (``strength`` of its
    contrast) on to x = 150 (a clutter stroke touching its end); with ``swings``, that many
    stretches of the thread itself at 0.6 of its contrast (a dim thread's own ups and downs)."""
    path = line([10.0, 30.0], [150.0, 30.0])
    parts = [(line([10.0, 30.0], [gap[0], 30.0]), 1.0), (line([gap[1], 30.0], [150.0, 30.0]), strength)]
    image = painted(SHAPE, parts)
    if swings:
        for k in range(swings):
            x0 = 15.0 + 12.0 * k
            piece = line([x0, 30.0], [x0 + 5.0, 30.0])
            weight = ridge_response(SHAPE, piece, 1.2)[..., None]
            image = np.clip(image - 0.4 * weight * (THREAD - BACKGROUND), 0, 255).astype(np.uint8)
    return path, image


def test_a_fainter_line_after_a_gap_is_cut_at_the_step_down():
    path, image = stroke_past_the_end()
    # 0.75 of the thread's contrast: above the level (0.6), so the plain rule keeps it
    assert appearance_run(path, image, halfwidth=1.5, level=0.6) is None
    run = appearance_run(path, image, halfwidth=1.5, level=0.6, step=0.85)
    assert run is not None and run[1] is False and abs(path[run[0], 0] - 120.0) <= 4.0


def test_the_step_down_needs_a_gap_a_fainter_line_a_short_one_and_a_steady_thread():
    # no gap: the thread's own contrast stepping down (it passes onto other ground)
    path, image = stroke_past_the_end(gap=(120.0, 120.0))
    assert appearance_run(path, image, halfwidth=1.5, level=0.6, step=0.85) is None
    # a line as strong as the thread past a gap: a thread crossing something, not another line
    path, image = stroke_past_the_end(strength=1.0)
    assert appearance_run(path, image, halfwidth=1.5, level=0.6, step=0.85) is None
    # the fainter part more than a quarter of the centreline: the thread's own far part
    path, image = stroke_past_the_end(gap=(90.0, 94.0))
    assert appearance_run(path, image, halfwidth=1.5, level=0.6, step=0.85) is None
    # a thread whose own contrast swings as low (a dim one): left alone
    path, image = stroke_past_the_end(swings=6)
    assert appearance_run(path, image, halfwidth=1.5, level=0.6, step=0.85) is None
    path, image = stroke_past_the_end(swings=1)
    assert appearance_run(path, image, halfwidth=1.5, level=0.6, step=0.85) is not None


@pytest.mark.parametrize("name", PLUGINS)
def test_both_views_are_cut_at_a_gap_before_a_fainter_line_with_appearance_step(name):
    """Both views' thread ends at x = 110 and, 4 px on, a line at 0.75 of its contrast carries on
    to x = 130 (a clutter stroke touching the end): above the level, so only the step cuts it."""
    inputs = _views(beyond=0.75, painted_to={"left": 110.0, "right": 110.0}, gap_px=4.0)
    before, plain, _ = trace_both_views(name, inputs, appearance_level=0.6)
    assert all(np.array_equal(plain[v]["centerline"], before[v]["centerline"]) for v in ("left", "right"))
    _, stepped, _ = trace_both_views(name, inputs, appearance_level=0.6, appearance_step=0.85)
    for view, shift in (("left", 0.0), ("right", 30.0)):
        assert before[view]["end"][0] + shift > 122.0
        assert abs(stepped[view]["end"][0] + shift - 110.0) < 4.0, (view, stepped[view]["end"])
