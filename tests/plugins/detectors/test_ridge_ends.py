"""The line-end proposals (`suturekit.plugins.detectors.ridge_ends`) and the detector's fallback
to them when the reconciled tips are in doubt."""
from __future__ import annotations

import cv2
import numpy as np
import pytest
from suturekit.framework.plugin import StageContext
from skimage.morphology import skeletonize
from suturekit.framework.imageops import to_gray
from suturekit.plugins.detectors import ridge_ends
from suturekit.plugins.detectors.lstm import LSTMDetector, SeenView, image_to_float
from suturekit.plugins.detectors.ridge_ends import (
    fill_holes,
    line_skeleton,
    longest_path,
    ridge_end_points,
    thin_longest,
    thread_path_points,
)


def _curve(a, b, bend=40.0, n=200):
    """Points of a bent curve from a to b."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    t = np.linspace(0, 1, n)[:, None]
    normal = np.array([-(b - a)[1], (b - a)[0]]) / np.linalg.norm(b - a)
    return a + t * (b - a) + bend * np.sin(np.pi * t) * normal


def _draw(image, points, value, width):
    cv2.polylines(image, [np.round(points * 16).astype(np.int32)], False, value, width, cv2.LINE_AA, shift=4)


def _nearest(points, target):
    return float(np.min(np.hypot(*(np.asarray(points) - target).T))) if len(points) else np.inf


@pytest.mark.parametrize("background, line", [(0.8, 0.2), (0.2, 0.9)], ids=["dark line", "bright line"])
def test_the_ends_of_a_line_are_found_whatever_its_polarity(background, line):
    image = np.full((300, 420), background, np.float32)
    a, b = (60.0, 90.0), (350.0, 220.0)
    _draw(image, _curve(a, b), line, 5)
    image += np.random.default_rng(0).normal(0, 0.01, image.shape).astype(np.float32)
    ends = ridge_end_points(image)
    # the skeleton's end lies a little inside the line's (the refiner then moves to the tip);
    # a blunt end may fork into two short spurs
    assert 2 <= len(ends) <= 4
    assert _nearest(ends, a) <= 12 and _nearest(ends, b) <= 12


def test_a_tube_with_a_stripe_on_its_axis_still_has_two_ends():
    """A dark thread lit from near the camera: a bright stripe on its axis; without closing the
    holes between its two rims the skeleton would be a ring round the stripe with no end."""
    image = np.full((300, 420), 0.8, np.float32)
    a, b = (60.0, 90.0), (350.0, 220.0)
    curve = _curve(a, b)
    _draw(image, curve, 0.15, 11)
    _draw(image, curve[8:-8], 0.7, 3)
    ends = ridge_end_points(image)
    assert _nearest(ends, a) <= 12 and _nearest(ends, b) <= 12


def test_only_the_longest_lines_give_ends():
    image = np.full((300, 420), 0.8, np.float32)
    long_line, short_line = ((40.0, 60.0), (380.0, 80.0)), ((100.0, 220.0), (160.0, 230.0))
    _draw(image, _curve(*long_line, bend=20), 0.2, 4)
    _draw(image, _curve(*short_line, bend=5), 0.2, 4)
    both = ridge_end_points(image)
    longest = ridge_end_points(image, components=1)
    assert all(_nearest(both, p) <= 12 for p in long_line + short_line)
    assert all(_nearest(longest, p) <= 12 for p in long_line)
    assert all(_nearest(longest, p) > 30 for p in short_line)
    assert len(ridge_end_points(np.full((300, 420), 0.5, np.float32))) == 0  # a flat image: no line


def test_the_longest_path_runs_between_the_two_farthest_ends():
    """A T of skeleton pixels: a bar 80 long, a stem of 30 from its middle: the path is the bar."""
    skeleton = np.zeros((60, 100), bool)
    skeleton[10, 10:90] = True
    skeleton[11:41, 50] = True
    ys, xs = np.nonzero(skeleton)
    path = longest_path(skeleton, ys, xs)
    assert {tuple(path[0]), tuple(path[-1])} == {(10, 10), (89, 10)}
    assert len(path) == 80 and np.all(np.abs(np.diff(path, axis=0)).max(axis=1) == 1)  # 8-connected steps
    # a path of one pixel
    single = np.zeros((5, 5), bool)
    single[2, 2] = True
    assert longest_path(single, *np.nonzero(single)).tolist() == [[2, 2]]


@pytest.mark.parametrize("stroke", [True, False], ids=["a stroke touching the tip", "a free tip"])
def test_thread_points_reach_the_tip_where_a_clutter_stroke_runs_on_from_it(stroke):
    """A long dark thread (the noise scenario's: black, 6 px) whose tip a grey clutter stroke
    (3 px) touches and runs on from for 150 px: the longest path goes on along the stroke past
    the tip, and the point where its grey steps lies at the tip; without the stroke the path's
    end does. Short clutter strokes elsewhere are not the longest line."""
    image = np.full((420, 640), 0.8, np.float32)
    tip, end = np.array([420.0, 300.0]), np.array([80.0, 80.0])
    _draw(image, _curve(end, tip, bend=60), 0.1, 6)
    if stroke:
        _draw(image, _curve(tip + (2, 2), (560.0, 330.0), bend=-40), 0.45, 3)
    _draw(image, _curve((480.0, 60.0), (600.0, 110.0), bend=10), 0.45, 3)
    image += np.random.default_rng(1).normal(0, 0.01, image.shape).astype(np.float32)
    points = thread_path_points(image)
    assert _nearest(points, tip) <= 8 and _nearest(points, end) <= 12
    assert all(_nearest(points, p) > 40 for p in ((480.0, 60.0), (600.0, 110.0)))
    assert len(points) <= 8  # three steps at each end and one grey step each
    assert len(thread_path_points(np.full((300, 420), 0.5, np.float32))) == 0
    small, skeleton = line_skeleton(np.full((300, 420), 0.5, np.float32))
    assert small.shape == skeleton.shape == (150, 210) and not skeleton.any()
    assert not line_skeleton(np.zeros((5, 5), np.float32))[1].any()  # too small for the line map


@pytest.mark.parametrize("thread_points", [True, False])
def test_the_points_along_the_longest_line_are_refined_when_the_lstm_proposes_nothing_there(monkeypatch, thread_points):
    """The LSTM's only proposal lies far from the line's end (its cells all at 0); with
    thread_points (the default) the points along the longest line are refined too and one of
    them reaches the tip."""
    detector = LSTMDetector(LSTMDetector.Params(threshold=0.5, thread_points=thread_points))
    assert LSTMDetector.Params().thread_points
    detector.refiner = _EndRefiner()
    detector.refiner.channels = detector.channels
    image = np.full((300, 420, 3), 200, np.uint8)
    _draw(image, _curve((60.0, 250.0), _EndRefiner.tip, bend=30), (40, 40, 40), 5)
    monkeypatch.setattr(detector, "predict", lambda image, as_float=None: (np.zeros((3, 15, 20), np.float32), np.zeros((3, 15, 20, 2), np.float32)))
    found = detector.detect(image)
    if thread_points:
        assert found[0, :2].tolist() == list(_EndRefiner.tip) and found[0, 2] >= 0.5
    else:
        assert np.hypot(*(found[0, :2] - _EndRefiner.tip)) > 20


def _ranked_components(skeleton, count):
    """The ``count`` skeleton components with the most pixels (ties in raster order), as one mask."""
    n, labels, stats, _ = cv2.connectedComponentsWithStats(skeleton.astype(np.uint8), connectivity=8)
    top = np.argsort(-stats[1:, cv2.CC_STAT_AREA], kind="stable")[:count] + 1
    return np.isin(labels, top) & skeleton


@pytest.mark.parametrize("seed", range(4))
def test_thinning_only_the_longest_lines_gives_their_pixels_of_the_whole_skeleton(seed):
    """Random blobs, strokes and specks, and lines of equal length (ties at the cut): the
    ``longest`` largest components of `thin_longest` are those of thinning the whole mask, pixel
    for pixel, and it leaves most small components out."""
    rng = np.random.default_rng(seed)
    image = np.zeros((240, 320), np.uint8)
    for _ in range(12):
        cv2.circle(image, tuple(int(v) for v in rng.integers(0, 320, 2)), int(rng.integers(3, 25)), 255, -1)
    for _ in range(10):
        a, b = rng.integers(0, 240, 2), rng.integers(0, 320, 2)
        cv2.line(image, (int(b[0]), int(a[0])), (int(b[1]), int(a[1])), 255, int(rng.integers(1, 6)))
    for k in range(3):  # three equal bars
        image[20 + 8 * k: 23 + 8 * k, 200:260] = 255
    image[rng.random(image.shape) < 0.01] = 255  # specks
    mask = image > 0
    whole = skeletonize(mask)
    for longest in (1, 2, 4, 6):
        lazy = thin_longest(mask, longest)
        assert np.array_equal(_ranked_components(lazy, longest), _ranked_components(whole, longest))
        assert (lazy <= whole).all()  # every thinned pixel is one of the whole skeleton's
    assert thin_longest(mask, 2).sum() < whole.sum()
    assert not thin_longest(np.zeros((30, 30), bool), 4).any()


def test_the_detector_builds_the_line_map_once_and_gives_the_fallback_the_same_ends(monkeypatch):
    """`detect` keeps the view's line map (for thread_points) and `with_line_ends` takes its ends
    from it: the same ends as from the picture's own grey, with no second `line_skeleton`."""
    detector = LSTMDetector(LSTMDetector.Params(threshold=0.5))
    detector.refiner = _EndRefiner()
    detector.refiner.channels = detector.channels
    image = np.full((300, 420, 3), 200, np.uint8)
    _draw(image, _curve((60.0, 250.0), (330.0, 80.0), bend=30), (40, 40, 40), 5)
    _draw(image, _curve((80.0, 40.0), (200.0, 90.0), bend=10), (90, 90, 90), 3)
    calls = []
    built = ridge_ends.line_skeleton
    monkeypatch.setattr(ridge_ends, "line_skeleton", lambda *a, **k: calls.append(k) or built(*a, **k))
    detector.detect(image, StageContext(stage="detect", view="left", rng=np.random.default_rng(0)))
    seen = detector._seen["left"]
    assert len(calls) == 1 and seen.lines is not None
    refined = np.array([[5.0, 5.0, 0.2]])
    with_cached = detector.with_line_ends("left", refined)
    assert len(calls) == 1
    detector._seen["left"] = seen._replace(lines=None)
    assert np.array_equal(detector.with_line_ends("left", refined), with_cached)
    assert len(calls) == 2 and len(with_cached) > 1


@pytest.mark.parametrize("kind", ["uint8 BGR", "uint8 BGRA", "uint16 BGR", "float BGR", "uint8 grey"])
def test_the_detectors_grey_of_its_picture_is_to_gray_of_the_image(kind):
    rng = np.random.default_rng(3)
    image = {"uint8 BGR": lambda: rng.integers(0, 256, (40, 50, 3)).astype(np.uint8),
             "uint8 BGRA": lambda: rng.integers(0, 256, (40, 50, 4)).astype(np.uint8),
             "uint16 BGR": lambda: rng.integers(0, 65536, (40, 50, 3)).astype(np.uint16),
             "float BGR": lambda: rng.uniform(-0.2, 1.2, (40, 50, 3)),
             "uint8 grey": lambda: rng.integers(0, 256, (40, 50)).astype(np.uint8)}[kind]()
    for channels in (1, 3):
        assert np.array_equal(LSTMDetector.gray_of(image, image_to_float(image, channels)), to_gray(image))


def test_fill_holes_closes_small_holes_only():
    mask = np.zeros((40, 60), bool)
    mask[5:15, 5:15] = True
    mask[8:11, 8:11] = False  # a hole of 9 pixels
    mask[20:38, 20:58] = True
    mask[22:36, 22:56] = False  # a hole of 14 x 34 pixels
    filled = fill_holes(mask, max_hole_px=100)
    assert filled[8:11, 8:11].all() and not filled[22:36, 22:56].any()
    assert not filled[0, 0] and (filled | ~mask).all()


def _ctx():
    return StageContext(stage="detect", view=None, rng=np.random.default_rng(0))


def test_tips_in_doubt():
    detector = LSTMDetector(LSTMDetector.Params(threshold=0.5))

    def outputs(left, right):
        return {v: {"tip": np.asarray(c[0][:2], float), "candidates": np.asarray(c, float).reshape(-1, 3)} for v, c in (("left", left), ("right", right))}

    assert not detector.tips_in_doubt(outputs([[500, 60, 0.9]], [[400, 62, 0.8]]))
    assert detector.tips_in_doubt(outputs([[500, 60, 0.9]], [[400, 62, 0.3]]))  # one view unsure
    assert detector.tips_in_doubt(outputs([[500, 60, 0.9]], [[400, 80, 0.8]]))  # different rows


class _EndRefiner:
    """A refiner stand-in: the tip at (300, 61) of the picture, found from within 20 px."""

    tip = (300.0, 61.0)

    def refine(self, picture, points, prior_weight=0.0):
        points = np.asarray(points, np.float64).reshape(-1, 3)
        near = np.hypot(points[:, 0] - self.tip[0], points[:, 1] - self.tip[1]) <= 20
        out = np.where(near[:, None], [[*self.tip, 0.9]], np.column_stack([points[:, :2], np.full(len(points), 0.1)]))
        return out[np.argsort(-out[:, 2], kind="stable")]


@pytest.mark.parametrize("fallback", [True, False])
def test_reconcile_looks_at_the_line_ends_when_the_tips_are_in_doubt(fallback):
    """The right view's LSTM proposed only a clutter point on another row; the thread's end is
    the end of the one line in its picture. With the fallback the line's end is refined, and
    the pair on one row wins; without it the right view keeps the clutter point."""
    # row_pairing off: it would look along the left tip's row too (test_lstm tests it)
    detector = LSTMDetector(LSTMDetector.Params(threshold=0.5, stereo_search=False, ridge_fallback=fallback, row_pairing=False))
    detector.refiner = _EndRefiner()
    left = np.array([[500.0, 61.0, 0.9]])
    clutter = np.array([[100.0, 250.0, 0.8]])
    right_picture = np.full((300, 420), 0.8, np.float32)
    _draw(right_picture, _curve((60.0, 200.0), _EndRefiner.tip, bend=30), 0.2, 5)
    outputs = {"left": {"tip": left[0, :2].copy(), "candidates": left}, "right": {"tip": clutter[0, :2].copy(), "candidates": clutter}}
    detector._seen = {"left": SeenView(np.zeros((300, 600), np.float32), (0, 0), left), "right": SeenView(right_picture, (0, 0), clutter)}
    reconciled = detector.reconcile(outputs, _ctx())
    assert detector._seen == {}
    if fallback:
        assert reconciled["right"]["tip"].tolist() == [300.0, 61.0]
        assert reconciled["right"]["candidates"][0, 2] >= 0.5
    else:
        assert reconciled["right"]["tip"].tolist() == [100.0, 250.0]


@pytest.mark.parametrize("second_confidence, stands", [(0.9, True), (0.55, False), (0.2, False)])
def test_the_choice_among_the_line_ends_stands_only_if_it_is_not_in_doubt(monkeypatch, second_confidence, stands):
    """The first reconciliation is in doubt (the right view unsure); the one with the line ends
    replaces it only if it gives a pair on one row that reaches ``ridge_accept`` (0.6) in both
    views: 0.55 is above the threshold (0.5) but not enough."""
    detector = LSTMDetector(LSTMDetector.Params(threshold=0.5))
    detector.refiner = _EndRefiner()
    first = {"left": {"tip": np.array([500.0, 61.0]), "candidates": np.array([[500.0, 61.0, 0.9]])},
             "right": {"tip": np.array([100.0, 250.0]), "candidates": np.array([[100.0, 250.0, 0.3]])}}
    second = {"left": {"tip": np.array([200.0, 150.0]), "candidates": np.array([[200.0, 150.0, second_confidence]])},
              "right": {"tip": np.array([120.0, 151.0]), "candidates": np.array([[120.0, 151.0, 0.9]])}}
    calls = []
    monkeypatch.setattr(detector, "weigh_and_search", lambda outputs, refined, ctx: calls.append(refined) or (first if len(calls) == 1 else second))
    monkeypatch.setattr(detector, "with_line_ends", lambda view, refined: refined)
    picture = np.zeros((300, 600), np.float32)
    detector._seen = {v: SeenView(picture, (0, 0), np.array([[1.0, 1.0, 0.5]])) for v in ("left", "right")}
    reconciled = detector.reconcile({v: dict(o) for v, o in first.items()}, _ctx())
    assert len(calls) == 2
    assert reconciled["left"]["tip"].tolist() == ([200.0, 150.0] if stands else [500.0, 61.0])

