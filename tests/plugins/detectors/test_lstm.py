"""The LSTM tip detector plugin (onnxruntime only): decoding, NMS, pixel mapping, the bundled
model on synthetic scenes, the stereo reconciliation and running without torch."""
from __future__ import annotations

import json
import subprocess
import sys
from typing import ClassVar

import numpy as np
import pytest
from suturekit.framework.errors import UsageError
from suturekit.framework.plugin import StageContext
from suturekit.plugins.detectors import lstm
from suturekit.plugins.detectors.lstm import (
    BUNDLED_MODEL,
    LSTMDetector,
    SeenView,
    decode_cells,
    from_input_pixels,
    prepare_image,
    suppress_nearby,
    to_input_pixels,
)


def _ctx(view="left", shape=None):
    return StageContext(stage="detect", view=view, rng=np.random.default_rng(0), image_shape=shape)


# ------------------------------------------------------------------------------ pure functions
def test_decode_stops_at_the_first_step_below_threshold():
    confidence = np.zeros((3, 15, 20))
    position = np.zeros((3, 15, 20, 2))
    confidence[:, 2, 3] = [0.9, 0.3, 0.8]  # step 2 is high but comes after a low step
    position[:, 2, 3] = [[10, 20], [30, 40], [50, 60]]
    confidence[:, 5, 5] = [0.7, 0.6, 0.1]
    position[:, 5, 5] = [[100, 100], [200, 200], [300, 300]]
    cand = decode_cells(confidence, position, threshold=0.5)
    assert cand.tolist() == [[10, 20, 0.9], [100, 100, 0.7], [200, 200, 0.6]]
    assert decode_cells(confidence, position, threshold=0.95).shape == (0, 3)


def test_suppress_nearby_keeps_the_best_of_each_cluster():
    cand = np.array([[0, 0, 0.9], [10, 0, 0.8], [30, 0, 0.7], [30, 15, 0.6], [100, 100, 0.5]], float)
    assert suppress_nearby(cand, 16.0)[:, 2].tolist() == [0.9, 0.7, 0.5]
    assert suppress_nearby(cand, 16.0, limit=2)[:, 2].tolist() == [0.9, 0.7]
    assert len(suppress_nearby(cand, 0.0)) == 5


def test_pixel_mapping_matches_the_generator_label_box():
    # truth.json's tip_box_640x480 of a tip at (638.039546, 601.477822) in a 1280x720 image
    xy = to_input_pixels(np.array([[638.039546, 601.477822]]), (1280, 720))[0]
    assert np.allclose(xy, [302.77 + 16, 384.819 + 16], atol=1e-3)
    back = from_input_pixels(xy[None], (1280, 720))[0]
    assert np.allclose(back, [638.039546, 601.477822])


def test_prepare_image_types_and_standardisation():
    rng = np.random.default_rng(0)
    bgr8 = rng.integers(0, 256, (720, 1280, 3), dtype=np.uint8)
    x = prepare_image(bgr8, channels=3)
    assert x.shape == (1, 3, 480, 640) and x.dtype == np.float32
    assert np.abs(x).max() < lstm.SQUASH
    unsquashed = np.arctanh(x / lstm.SQUASH) * lstm.SQUASH
    assert abs(float(unsquashed.mean())) < 1e-3 and float(unsquashed.std()) == pytest.approx(1.0, abs=1e-3)
    x16 = prepare_image(bgr8.astype(np.uint16) * 257, channels=3)
    assert np.abs(x16 - x).max() < 1e-3
    grey = prepare_image(bgr8[:, :, 0], channels=3)
    assert grey.shape == (1, 3, 480, 640) and np.array_equal(grey[0, 0], grey[0, 2])
    assert prepare_image(bgr8, channels=1).shape == (1, 1, 480, 640)
    flat = prepare_image(np.full((480, 640), 100, np.uint8), channels=1)
    assert np.all(np.isfinite(flat)) and np.abs(flat).max() < 1e-3


def test_average_with_mirror_maps_cells_and_positions():
    rng = np.random.default_rng(0)
    confidence = rng.uniform(0, 1, (3, 15, 20))
    position = rng.uniform(0, 639, (3, 15, 20, 2))
    mirrored_position = position[:, :, ::-1].copy()
    mirrored_position[..., 0] = 639 - mirrored_position[..., 0]
    # the mirror image's outputs of a perfectly symmetric model: averaging changes nothing
    conf, pos = lstm.average_with_mirror(confidence, position, confidence[:, :, ::-1], mirrored_position)
    assert np.allclose(conf, confidence) and np.allclose(pos, position)
    # a cell seen only in one pass keeps that pass's position, at half the confidence
    other = np.zeros_like(confidence)
    conf, pos = lstm.average_with_mirror(confidence, position, other, mirrored_position * 0)
    assert np.allclose(conf, confidence / 2) and np.allclose(pos, position)


# --------------------------------------------------------------------------------- the plugin
def test_missing_or_bad_model_is_a_usage_error(tmp_path):
    with pytest.raises(UsageError, match="not found"):
        LSTMDetector(LSTMDetector.Params(model=str(tmp_path / "nope.onnx")))
    (tmp_path / "junk.onnx").write_bytes(b"\x00junk")
    with pytest.raises(UsageError, match="ONNX"):
        LSTMDetector(LSTMDetector.Params(model=str(tmp_path / "junk.onnx")))


def test_params_are_validated():
    from pydantic import ValidationError

    with pytest.raises(ValidationError):
        LSTMDetector.Params(threshold=1.5)
    with pytest.raises(ValidationError):
        LSTMDetector.Params(max_candidates=0)
    with pytest.raises(ValidationError):
        LSTMDetector.Params(bogus=1)


def test_registers_through_the_hook():
    from suturekit.framework.registry import build_registry

    registry = build_registry(builtins=["suturekit.plugins.detectors.lstm"], entry_points=False)
    assert registry.get("detector", "lstm") is LSTMDetector


@pytest.fixture(scope="module")
def synth_scenes():
    """Two rendered scenes (light board, porcine) at 1280x720, never seen in training (the
    shipped model's data seeds are 20240601 and 20240602)."""
    from suturekit.framework.synth import generate_scene

    return [generate_scene(seed, scenario, None, (1280, 720)) for seed, scenario in ((7, "light"), (11, "porcine"))]


@pytest.fixture(scope="module")
def detector():
    return LSTMDetector()


def test_bundled_model_finds_the_tip(synth_scenes, detector):
    # The bundled detector (LSTM + refiner) on two unseen scenes, given the original (not
    # rectified) views: it puts the tip of both porcine views to about a pixel, confidently,
    # and misses the light board's right view (MODEL_CARD.md has its held-out numbers). Hold it
    # to that, not more.
    errors, confident = [], []
    for scene in synth_scenes:
        for view in ("left", "right"):
            image = getattr(scene, view)
            cand = detector.detect(image, _ctx(view, image.shape[:2]))
            truth = np.asarray(scene.truth[view]["tip_px"])
            assert cand.shape[1] == 3 and np.all(np.diff(cand[:, 2]) <= 0)
            errors.append(float(np.hypot(*(cand[0, :2] - truth))))
            confident.append(bool(cand[0, 2] >= detector.threshold))
            # a 16-bit version of the same image gives the same tip
            wide = detector.detect(image.astype(np.uint16) * 257, _ctx(view))
            assert np.hypot(*(wide[0, :2] - cand[0, :2])) < 1.0
    assert errors[2] < 2.0 and errors[3] < 2.0 and confident[2] and confident[3], (errors, confident)
    assert sum(e < 6.0 for e in errors) >= 3, errors


def test_flip_average_is_mirror_symmetric(synth_scenes):
    detector = LSTMDetector(LSTMDetector.Params(flip_average=True, threshold=0.05, refine=False))  # the LSTM alone is mirrored
    image = synth_scenes[1].left
    cand = detector.detect(image, _ctx())
    mirrored = detector.detect(np.ascontiguousarray(image[:, ::-1]), _ctx())
    mirrored[:, 0] = image.shape[1] - 1 - mirrored[:, 0]
    assert len(cand) == len(mirrored) >= 1
    assert np.allclose(cand[0], mirrored[0], atol=0.05)


def test_candidates_are_in_the_given_image_pixels(synth_scenes):
    import cv2

    # the LSTM's candidates (the refiner looks at the image's own pixels, so its second look
    # differs between sizes; its mapping is the patch centre, tested in test_refiner.py)
    detector = LSTMDetector(LSTMDetector.Params(refine=False))
    image = synth_scenes[0].left
    half = cv2.resize(image, (640, 360), interpolation=cv2.INTER_AREA)
    full = detector.detect(image, _ctx())[0, :2]
    small = detector.detect(half, _ctx())[0, :2]
    assert np.allclose((small + 0.5) * 2 - 0.5, full, atol=3.0)


class _Scripted(LSTMDetector):
    """The bundled model's session, but the raw outputs scripted per view."""

    script: ClassVar[dict] = {}

    def predict(self, image, **_):
        return self.script[self._view]

    def detect(self, image, ctx=None):
        self._view = ctx.view
        return super().detect(image, ctx)


def _cells(*boxes):
    """Raw outputs with one decoded box per (row, col, x, y, confidence)."""
    confidence = np.zeros((3, 15, 20), np.float32)
    position = np.zeros((3, 15, 20, 2), np.float32)
    for row, col, x, y, c in boxes:
        confidence[0, row, col] = c
        position[0, row, col] = (x, y)
    return confidence, position


def test_reconcile_picks_the_candidates_on_one_rectified_row():
    detector = _Scripted(LSTMDetector.Params(refine=False))
    # Best-scoring candidates are on different rows; the second-best pair shares row 300.
    detector.script = {
        "left": _cells((3, 10, 330.0, 100.0, 0.95), (9, 12, 400.0, 300.0, 0.80)),
        "right": _cells((12, 8, 260.0, 380.0, 0.90), (9, 11, 360.0, 301.0, 0.75)),
    }
    image = np.zeros((480, 640, 3), np.uint8)
    outputs = {view: detector.run({"image": image}, _ctx(view, (480, 640))) for view in ("left", "right")}
    assert outputs["left"]["tip"].tolist() == [330.0, 100.0]  # each view alone takes its best
    assert len(outputs["left"]["candidates"]) == 2
    reconciled = detector.reconcile(outputs, _ctx(None))
    assert reconciled["left"]["tip"].tolist() == [400.0, 300.0]
    assert reconciled["right"]["tip"].tolist() == [360.0, 301.0]


def test_fallback_and_threshold():
    detector = _Scripted(LSTMDetector.Params(refine=False))
    detector.script = {"left": _cells((3, 10, 330.0, 100.0, 0.3))}
    image = np.zeros((480, 640), np.uint8)
    assert detector.detect(image, _ctx())[:, :2].tolist() == [[330.0, 100.0]]
    strict = _Scripted(LSTMDetector.Params(fallback=False, refine=False))
    strict.script = detector.script
    from suturekit.framework.errors import ReconstructionError

    with pytest.raises(ReconstructionError, match="no tip candidate"):
        strict.run({"image": image}, _ctx())


def test_content_window_is_the_valid_box_padded():
    valid = np.zeros((100, 200), bool)
    valid[20:61, 50:151] = True
    assert lstm.content_window(valid, pad=8) == (42, 12, 159, 69)
    assert lstm.content_window(valid, pad=30) == (20, 0, 181, 91)  # clipped to the image
    assert lstm.content_window(np.zeros((100, 200), bool)) == (0, 0, 200, 100)


class _Rect:
    """A rectification stand-in: only its valid pixels."""

    def __init__(self, valid):
        self.valid = valid

    def valid_mask(self, view, margin=2):
        return self.valid


def test_detect_looks_at_the_valid_box_only():
    detector = _Scripted(LSTMDetector.Params(refine=False))
    detector.script = {"left": _cells((3, 10, 319.5, 239.5, 0.9))}  # the middle of the 640x480 input
    image = np.zeros((720, 1280, 3), np.uint8)
    valid = np.zeros((720, 1280), bool)
    valid[108:613, 300:1100] = True  # the box (292, 100)-(1108, 621) with the padding
    ctx = StageContext(stage="detect", view="left", rng=np.random.default_rng(0), rectification=_Rect(valid), image_shape=(720, 1280))
    seen = []
    detector.predict = lambda im, **_: (seen.append(im.shape), detector.script["left"])[1]
    cand = detector.detect(image, ctx)
    assert seen == [(521, 816, 3)]
    assert np.allclose(cand[0, :2], [292 + 816 / 2 - 0.5, 100 + 521 / 2 - 0.5])
    off = LSTMDetector.Params(refine=False, crop_to_valid=False)
    whole = _Scripted(off)
    whole.script = detector.script
    assert np.allclose(whole.detect(image, ctx)[0, :2], [639.5, 359.5])


def test_plugin_runs_without_torch(tmp_path):
    import cv2
    from helpers.fake_tips import fake_tip_image

    left, _, _ = fake_tip_image(np.random.default_rng(0), (1280, 720), "light")
    cv2.imwrite(str(tmp_path / "img.png"), left)
    code = (
        "import sys, json, cv2\n"
        "from suturekit.plugins.detectors.lstm import LSTMDetector\n"
        "det = LSTMDetector()\n"
        f"cand = det.detect(cv2.imread({str(tmp_path / 'img.png')!r}))\n"
        "print(json.dumps({'torch': 'torch' in sys.modules, 'n': len(cand)}))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=False)
    assert out.returncode == 0, out.stderr
    result = json.loads(out.stdout.strip().splitlines()[-1])
    assert result == {"torch": False, "n": result["n"]} and result["n"] >= 1


def test_bundled_model_is_small_and_documented():
    from suturekit.plugins.detectors.refiner import BUNDLED_REFINER, REFINER_FORMAT, TipRefiner

    assert BUNDLED_MODEL.is_file() and BUNDLED_REFINER.is_file()
    assert BUNDLED_MODEL.stat().st_size + BUNDLED_REFINER.stat().st_size <= 10 * 1024 * 1024
    refiner = TipRefiner()
    assert refiner.metadata["format"] == REFINER_FORMAT and 0 < float(refiner.metadata["threshold"]) < 1
    assert LSTMDetector().threshold == pytest.approx(float(refiner.metadata["threshold"]))
    card = BUNDLED_MODEL.with_name("MODEL_CARD.md").read_text()
    assert "suturekit train" in card
    _, channels, metadata = lstm.load_session(BUNDLED_MODEL)
    assert metadata["format"] == lstm.MODEL_FORMAT and channels in (1, 3)


class _RowRefiner:
    """A refiner stand-in: a tip at (290, 41) of the picture it is given, found from within 20 px."""

    def refine(self, picture, points):
        points = np.asarray(points, np.float64).reshape(-1, 3)
        near = np.abs(points[:, 0] - 290) <= 20
        out = np.where(near[:, None], [[290.0, 41.0, 0.9]], np.column_stack([points[:, :2], np.full(len(points), 0.1)]))
        return out[np.argsort(-out[:, 2], kind="stable")]


def test_stereo_search_finds_the_other_views_tip_on_the_row():
    detector = LSTMDetector(LSTMDetector.Params(threshold=0.5))
    detector.refiner = _RowRefiner()
    picture = np.zeros((100, 600), np.float32)
    left = np.array([[500.0, 60.0, 0.9]])
    nothing = np.array([[100.0, 300.0, 0.8]])  # confident, but on another row
    detector._seen = {"right": SeenView(picture, (10, 20), nothing)}
    found = detector.search_row(left, nothing, "right")
    assert found.tolist() == [300.0, 61.0, 0.9]  # the picture's (290, 41) in the view's pixels
    # nothing to search: a confident candidate on the row already, a weak tip, or the tip on
    # the side of negative disparity (right of the left view's tip)
    assert detector.search_row(left, np.array([[320.0, 62.0, 0.6]]), "right") is None
    assert detector.search_row(np.array([[500.0, 60.0, 0.4]]), nothing, "right") is None
    assert detector.search_row(np.array([[250.0, 60.0, 0.9]]), nothing, "right") is None
    outputs = {
        "left": {"tip": left[0, :2].copy(), "candidates": left},
        "right": {"tip": nothing[0, :2].copy(), "candidates": nothing},
    }
    detector._seen = {"left": SeenView(picture, (0, 0), left), "right": SeenView(picture, (10, 20), nothing)}
    reconciled = detector.reconcile(outputs, _ctx(None))
    assert reconciled["right"]["tip"].tolist() == [300.0, 61.0]
    assert detector._seen == {}
    # the find competes with the view's other refined candidate (one tip per view), which falls
    # below the threshold (before, both stayed candidates: a false positive beside the tip)
    right = reconciled["right"]["candidates"]
    assert right[:, :2].tolist() == [[300.0, 61.0]] and right[0, 2] >= 0.5
    off = LSTMDetector(LSTMDetector.Params(threshold=0.5, stereo_search=False, row_pairing=False))
    off.refiner, off._seen = _RowRefiner(), {"left": SeenView(picture, (0, 0), left), "right": SeenView(picture, (10, 20), nothing)}
    plain = off.reconcile({k: dict(v, candidates=v["candidates"][:1]) for k, v in outputs.items()}, _ctx(None))
    assert len(plain["right"]["candidates"]) == 1 and plain["right"]["tip"].tolist() == [100.0, 300.0]


class _WeakRowRefiner(_RowRefiner):
    """`_RowRefiner` with its tip found at probability ``p``."""

    def __init__(self, p):
        self.p = p

    def refine(self, picture, points):
        out = super().refine(picture, points)
        out[out[:, 2] == 0.9, 2] = self.p
        return out


def _pairing(detector, left, right, offsets=((0, 0), (10, 20))):
    picture = np.zeros((100, 600), np.float32)
    detector._seen = {v: SeenView(picture, o, c) for v, o, c in zip(("left", "right"), offsets, (left, right))}
    outputs = {"left": {"tip": left[0, :2].copy(), "candidates": left}, "right": {"tip": right[0, :2].copy(), "candidates": right}}
    return detector.pair_on_rows(outputs)


def test_tips_on_different_rows_are_paired_along_the_rows():
    """The views' tips on rows 60 and 300 cannot both be the thread's; the refiner looks along
    each tip's row in the other view, and the pair with the higher product of probabilities wins."""
    detector = LSTMDetector(LSTMDetector.Params(threshold=0.5, stereo_search=False, ridge_fallback=False))
    detector.refiner = _RowRefiner()
    left, right = np.array([[500.0, 60.0, 0.3]]), np.array([[100.0, 300.0, 0.8]])
    # along row 60 in the right view: (300, 61) at 0.9 (product 0.27); along row 300 in the
    # left view (picture offset (0, 259)): (290, 300) at 0.9 (product 0.72): the left tip moves
    paired = _pairing(detector, left, right, offsets=((0, 259), (10, 20)))
    assert paired["left"]["tip"].tolist() == [290.0, 300.0] and paired["right"]["tip"].tolist() == [100.0, 300.0]
    assert paired["left"]["candidates"].tolist() == [[290.0, 300.0, 0.9], [500.0, 60.0, 0.3]]
    # the right tip more doubtful than the left: the right view's tip moves to the left's row
    paired = _pairing(detector, np.array([[500.0, 60.0, 0.8]]), np.array([[100.0, 300.0, 0.2]]), offsets=((0, 259), (10, 20)))
    assert paired["right"]["tip"].tolist() == [300.0, 61.0] and paired["left"]["tip"].tolist() == [500.0, 60.0]
    # in reconcile, only where the rows disagree, and only with row_pairing
    for pairing, expected in ((True, [300.0, 61.0]), (False, [100.0, 300.0])):
        d = LSTMDetector(LSTMDetector.Params(threshold=0.5, stereo_search=False, ridge_fallback=False, row_pairing=pairing))
        d.refiner = _RowRefiner()
        picture = np.zeros((100, 600), np.float32)
        left, right = np.array([[500.0, 60.0, 0.9]]), np.array([[100.0, 300.0, 0.8]])
        d._seen = {"left": SeenView(picture, (0, 0), left), "right": SeenView(picture, (10, 20), right)}
        outputs = {"left": {"tip": left[0, :2].copy(), "candidates": left}, "right": {"tip": right[0, :2].copy(), "candidates": right}}
        assert d.reconcile(outputs, _ctx(None))["right"]["tip"].tolist() == expected


@pytest.mark.parametrize("p, moves", [(0.3, True), (0.2, False)])
def test_a_row_pairing_find_must_reach_row_pairing_min(p, moves):
    detector = LSTMDetector(LSTMDetector.Params(threshold=0.5, row_pairing_min=0.25))
    detector.refiner = _WeakRowRefiner(p)
    paired = _pairing(detector, np.array([[500.0, 60.0, 0.9]]), np.array([[100.0, 300.0, 0.8]]))
    assert paired["right"]["tip"].tolist() == ([300.0, 61.0] if moves else [100.0, 300.0])


def test_a_look_refined_off_the_picture_is_not_a_find():
    class Outside(_RowRefiner):
        def refine(self, picture, points):
            out = super().refine(picture, points)
            out[out[:, 2] == 0.9, 0] = -3.0  # onto the replicated border left of the picture
            return out

    detector = LSTMDetector(LSTMDetector.Params(threshold=0.5))
    detector.refiner = Outside()
    detector._seen = {"right": SeenView(np.zeros((100, 600), np.float32), (10, 20), np.zeros((0, 3)))}
    assert detector.look_along_row((500.0, 60.0), "right", level=0.25) is None
    detector.refiner = _RowRefiner()
    assert detector.look_along_row((500.0, 60.0), "right", level=0.25).tolist() == [300.0, 61.0, 0.9]


def test_stereo_support_is_the_best_candidate_on_the_row_at_positive_disparity():
    left = np.array([[500.0, 60.0, 0.7], [200.0, 300.0, 0.6], [90.0, 400.0, 0.5]])
    # right: one on the first left candidate's row (disparity 100), a better one on the same row
    # but at negative disparity, one 5 px off the second candidate's row, one right of the third
    right = np.array([[400.0, 62.0, 0.4], [520.0, 61.0, 0.9], [150.0, 305.0, 0.8], [95.0, 400.0, 0.9]])
    support_left, support_right = lstm.stereo_support(left, right, tolerance=4.0)
    assert support_left.tolist() == [0.4, 0.0, 0.0]
    assert support_right.tolist() == [0.7, 0.0, 0.0, 0.0]
    assert lstm.stereo_support(left, np.zeros((0, 3)), 4.0)[0].tolist() == [0.0, 0.0, 0.0]
    assert lstm.stereo_support(np.zeros((0, 3)), right, 4.0)[1].tolist() == [0.0] * 4


def test_weigh_by_support_raises_the_odds_of_candidates_seen_in_both_views():
    p = np.array([0.2, 0.5, 0.5])
    weighed = lstm.weigh_by_support(p, np.array([0.0, 0.5, 1.0]), weight=8.0)
    assert weighed[0] == pytest.approx(0.2)  # no support: unchanged
    odds = weighed / (1 - weighed)
    assert odds[1] == pytest.approx(5.0) and odds[2] == pytest.approx(9.0)
    assert np.allclose(lstm.weigh_by_support(p, np.ones(3), weight=0.0), p)


def test_reconcile_prefers_the_tip_both_views_see():
    """Each view alone prefers a point the other view does not show (a clutter end); weighed by
    the other view's support, the tip both views show on one row wins in both."""
    detector = LSTMDetector(LSTMDetector.Params(threshold=0.45, stereo_search=False))
    picture = np.zeros((100, 600), np.float32)
    refined = {
        "left": np.array([[120.0, 80.0, 0.75], [500.0, 60.0, 0.70]]),
        "right": np.array([[330.0, 200.0, 0.75], [400.0, 61.0, 0.70]]),
    }
    outputs = {v: {"tip": detector.choose(r)[0, :2].copy(), "candidates": detector.choose(r)} for v, r in refined.items()}
    assert outputs["left"]["tip"].tolist() == [120.0, 80.0]  # alone, each view takes its best
    detector._seen = {v: SeenView(picture, (0, 0), r) for v, r in refined.items()}
    reconciled = detector.reconcile(outputs, _ctx(None))
    assert reconciled["left"]["tip"].tolist() == [500.0, 60.0]
    assert reconciled["right"]["tip"].tolist() == [400.0, 61.0]
    for view in ("left", "right"):  # the unsupported point falls below the threshold
        assert reconciled[view]["candidates"][:, 2].tolist() == sorted(reconciled[view]["candidates"][:, 2], reverse=True)
        assert len(reconciled[view]["candidates"]) == 1 and reconciled[view]["candidates"][0, 2] >= 0.45
    alone = LSTMDetector(LSTMDetector.Params(threshold=0.45, stereo_search=False, stereo_weight=0.0, row_pairing=False))
    alone._seen = {v: SeenView(picture, (0, 0), r) for v, r in refined.items()}
    # without the weighing both views keep their own best, on different rows: the pair on one
    # row is still chosen (`Detector.reconcile`), but from candidates that each view kept alone
    kept = alone.reconcile({v: dict(o) for v, o in outputs.items()}, _ctx(None))
    assert all(len(kept[v]["candidates"]) == 1 for v in ("left", "right"))
    assert kept["left"]["tip"].tolist() == [120.0, 80.0]


def test_without_fallback_a_view_left_without_candidates_is_a_reconstruction_error():
    from suturekit.framework.errors import ReconstructionError

    # right: alone its best (odds 2) is the tip with probability 0.625; the left view's support
    # (0.99) lifts its rival's odds from 0.2 to 1.8, and one tip per view leaves neither at 0.45
    detector = LSTMDetector(LSTMDetector.Params(threshold=0.45, stereo_search=False, fallback=False))
    picture = np.zeros((100, 600), np.float32)
    refined = {"left": np.array([[500.0, 60.0, 0.99]]), "right": np.array([[100.0, 300.0, 2 / 3], [400.0, 61.0, 1 / 6]])}
    alone = {v: detector.choose(r) for v, r in refined.items()}
    assert alone["right"][:, :2].tolist() == [[100.0, 300.0]] and alone["right"][0, 2] == pytest.approx(0.625)
    outputs = {v: {"tip": c[0, :2].copy(), "candidates": c} for v, c in alone.items()}
    detector._seen = {v: SeenView(picture, (0, 0), r) for v, r in refined.items()}
    with pytest.raises(ReconstructionError, match=r"detect\[right\].*stereo weighing"):
        detector.reconcile(outputs, StageContext(stage="detect", view=None, rng=np.random.default_rng(0)))
    assert detector._seen == {}


def test_alternative_pairs_are_other_pairs_on_one_row_best_first():
    from suturekit.plugins.detectors.lstm import alternative_pairs

    left = np.array([[500.0, 100.0, 0.9], [700.0, 300.0, 0.8], [640.0, 200.0, 0.5], [505.0, 101.0, 0.85]])
    right = np.array([[300.0, 100.5, 0.9], [450.0, 301.0, 0.6], [660.0, 200.0, 0.9], [420.0, 199.0, 0.1]])
    pairs = alternative_pairs(left, right, (500.0, 100.0), (300.0, 100.5), tolerance=4.0, apart_px=16.0, limit=5, min_product=0.01)
    got = [(tuple(a), tuple(b)) for a, b in pairs]
    # (700, 300)+(450, 301): 0.48; (640, 200)+(660, 200) has a negative disparity; (640, 200)+(420, 199): 0.05;
    # (505, 101)+(300, 100.5) is the chosen pair again
    assert got == [((700.0, 300.0), (450.0, 301.0)), ((640.0, 200.0), (420.0, 199.0))]
    assert len(alternative_pairs(left, right, (500.0, 100.0), (300.0, 100.5), tolerance=4.0, apart_px=16.0, limit=1, min_product=0.01)) == 1
    strict = alternative_pairs(left, right, (500.0, 100.0), (300.0, 100.5), tolerance=4.0, apart_px=16.0, limit=5, min_product=0.1)
    assert [(tuple(a), tuple(b)) for a, b in strict] == got[:1]
    assert alternative_pairs(left, right[:0], (500.0, 100.0), (300.0, 100.5), tolerance=4.0, apart_px=16.0, limit=5, min_product=0.0) == []
