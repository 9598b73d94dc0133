"""The tip refiner: patches, their standardisation, the training targets and augmentation, the
loss, a few training steps, the ONNX export and the refinement of candidates."""
from __future__ import annotations

import numpy as np
import pytest
from suturekit.plugins.detectors.refiner import (
    PATCH_PX,
    SQUASH,
    TipRefiner,
    extract_patches,
    prepare_patches,
)

torch = pytest.importorskip("torch", reason="the [train] extra")

from suturekit.plugins.detectors import refiner_training as rt


def test_extract_patches_cuts_at_sub_pixel_centres():
    rng = np.random.default_rng(0)
    image = rng.random((120, 150, 3)).astype(np.float32)
    half = (PATCH_PX - 1) / 2
    patch = extract_patches(image, [[40 + half, 30 + half]])[0]
    assert np.allclose(patch, image[30:30 + PATCH_PX, 40:40 + PATCH_PX], atol=1e-5)
    # half a pixel to the right: the average of two neighbours
    shifted = extract_patches(image, [[40.5 + half, 30 + half]])[0]
    assert np.allclose(shifted[:, :-1], 0.5 * (image[30:30 + PATCH_PX, 40:39 + PATCH_PX] + image[30:30 + PATCH_PX, 41:40 + PATCH_PX]), atol=1e-5)
    # beyond the border the edge repeats
    corner = extract_patches(image, [[0.0, 0.0]])[0]
    assert np.allclose(corner[:32, :32], image[0, 0], atol=1e-6)


def test_prepare_patches_is_bounded_and_per_patch():
    rng = np.random.default_rng(1)
    board = np.full((2, PATCH_PX, PATCH_PX, 3), 0.9, np.float32)
    board[0, 31:33] = 0.1  # a dark thread across a plain light board: far below the mean
    board[1] += rng.normal(0, 0.1, board[1].shape).astype(np.float32)
    x = prepare_patches(board)
    assert x.shape == (2, 3, PATCH_PX, PATCH_PX)
    assert np.abs(x).max() < SQUASH and x[0].min() < -0.8 * SQUASH
    assert abs(float(x[1].mean())) < 0.05 and float(x[1].std()) == pytest.approx(1.0, abs=0.1)
    flat = prepare_patches(np.full((1, PATCH_PX, PATCH_PX), 0.5, np.float32))
    assert flat.shape == (1, 1, PATCH_PX, PATCH_PX) and np.abs(flat).max() == 0.0


def test_nearest_offsets():
    offsets = rt.nearest_offsets([[0, 0], [100, 100]], [[10, 0], [90, 95]])
    assert offsets.tolist() == [[10, 0], [-10, -5]]
    assert np.all(rt.nearest_offsets([[5, 5]], np.zeros((0, 2))) == rt.NO_TIP)


def _dot_samples(offsets):
    """Contexts with a bright 3x3 dot at the given offsets from their centre."""
    n = len(offsets)
    contexts = np.full((n, rt.CONTEXT_PX, rt.CONTEXT_PX, 3), 40, np.uint8)
    centre = (rt.CONTEXT_PX - 1) / 2
    for i, (dx, dy) in enumerate(offsets):
        x, y = int(np.rint(centre + dx)), int(np.rint(centre + dy))
        contexts[i, y - 1:y + 2, x - 1:x + 2] = 250
    stat_pixels = np.full((1, rt.STAT_PIXELS, 3), 40, np.uint8)
    stat_pixels[0, ::100] = 250
    return rt.RefinerSamples(contexts, np.asarray(offsets, np.float64), np.zeros(n, np.int8), ["g"] * n, np.zeros(n, np.int32), stat_pixels)


def test_patch_batch_targets_follow_the_augmentation():
    offsets = [[0.5, 0.5], [8.5, -5.5], [-10.5, 3.5], [4.5, 12.5]] * 4
    samples = _dot_samples(offsets)
    config = rt.RefinerConfig(tip_shift_px=10.0, scales=1)
    patches, targets = rt.make_patch_batch(samples, range(len(offsets)), np.random.default_rng(3), config)
    centre = (PATCH_PX - 1) / 2
    for patch, target in zip(patches.numpy(), targets.numpy()):
        brightness = patch.mean(axis=0)
        y, x = np.unravel_index(np.argmax(brightness), brightness.shape)
        assert np.hypot(x - (centre + target[0]), y - (centre + target[1])) <= 2.0


def test_refiner_loss_ignores_the_band_between_positive_and_negative():
    config = rt.RefinerConfig(positive_px=6, negative_px=14)
    targets = torch.tensor([[1.0, 0.0], [10.0, 0.0], [30.0, 0.0], [rt.NO_TIP, rt.NO_TIP]])
    offsets = torch.zeros(4, 2)
    sure = torch.tensor([20.0, 0.0, -20.0, -20.0])  # right about all but the band
    loss, parts = rt.refiner_loss(sure, offsets, targets, config)
    flipped, _ = rt.refiner_loss(torch.tensor([20.0, 50.0, -20.0, -20.0]), offsets, targets, config)
    assert parts["confidence"] < 1e-6 and abs(loss.item() - flipped.item()) < 1e-6
    wrong, _ = rt.refiner_loss(-sure, offsets, targets, config)
    assert wrong.item() > loss.item() + 1
    # the offset counts where the tip is within reach only: rows 0 and 1, |1| + |10| pixels / 4
    assert parts["position"] == pytest.approx((1 + 10) / 4 / 4)


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    rng = np.random.default_rng(0)
    offsets = rng.uniform(-12, 12, size=(48, 2))
    samples = _dot_samples(offsets)
    samples.kinds[24:] = 3
    samples.tip_offsets[24:] = rt.NO_TIP
    samples.contexts[24:] = 40  # no dot: nothing to find
    config = rt.RefinerConfig(epochs=1, samples_per_epoch=32 * 30, batch_size=32, lr=2e-3, scales=1)
    torch.set_num_threads(1)
    history = []
    net = rt.train_refiner(samples, config, on_epoch=lambda e, n, r: history.append(r))
    path = rt.export_refiner(net, tmp_path_factory.mktemp("refiner") / "refiner.onnx", {"seed": 0})
    return net, path, samples, config


def test_a_few_steps_lower_the_loss(trained):
    net, _, samples, config = trained
    fresh = rt.TipPatchNet(3, rt.REACH_PX)
    rng = np.random.default_rng(9)
    patches, targets = rt.make_patch_batch(samples, range(len(samples)), rng, config)
    with torch.no_grad():
        before, _ = rt.refiner_loss(*fresh.eval()(patches), targets, config)
        after, _ = rt.refiner_loss(*net.eval()(patches), targets, config)
    assert after.item() < 0.8 * before.item()


def test_onnx_refiner_matches_torch_and_refines(trained):
    net, path, _, _ = trained
    refiner = TipRefiner(path)
    assert refiner.channels == 3 and refiner.metadata["format"] == "suturekit.tip-refiner/1"
    x = np.random.default_rng(2).normal(size=(5, 3, PATCH_PX, PATCH_PX)).astype(np.float32)
    logit, offset = refiner.session.run(None, {refiner.input_name: x})
    with torch.no_grad():
        t_logit, t_offset = net(torch.from_numpy(x))
    assert np.abs(logit - t_logit.numpy()).max() <= 1e-4 and np.abs(offset - t_offset.numpy()).max() <= 1e-4
    candidates = np.array([[50.0, 60.0, 0.9], [100.0, 40.0, 0.5]])
    image = np.full((120, 160, 3), 0.2, np.float32)
    out = refiner.refine(image, candidates)
    assert out.shape == (2, 3) and np.all(np.diff(out[:, 2]) <= 0) and np.all((out[:, 2] >= 0) & (out[:, 2] <= 1))
    # two looks move a candidate by at most twice the bounded offset (per axis)
    moved = np.abs(out[:, None, :2] - candidates[None, :, :2]).max(axis=2).min(axis=1)
    assert np.all(moved <= 2 * rt.REACH_PX + 1e-6)


def test_set_threshold_is_read_by_the_detector(trained, tmp_path):
    import shutil

    from suturekit.plugins.detectors.lstm import LSTMDetector

    _, path, _, _ = trained
    copy = tmp_path / "r.onnx"
    shutil.copy(path, copy)
    rt.set_threshold(copy, 0.35)
    rt.set_threshold(copy, 0.4)  # replaces, never duplicates
    refiner = TipRefiner(copy)
    assert refiner.metadata["threshold"] == "0.4"
    assert LSTMDetector(LSTMDetector.Params(refiner_model=str(copy))).threshold == pytest.approx(0.4)
    assert LSTMDetector(LSTMDetector.Params(refiner_model=str(copy), threshold=0.7)).threshold == pytest.approx(0.7)


def test_choose_refiner_threshold_maximises_f1():
    rows = [
        {"candidates": [[100, 100, 0.9], [300, 300, 0.4]], "truth": [100, 100], "image_size": (640, 480)},
        {"candidates": [[200, 200, 0.6], [400, 100, 0.3]], "truth": [200, 201], "image_size": (640, 480)},
    ]
    threshold, f1 = rt.choose_refiner_threshold(rows)
    assert 0.4 < threshold <= 0.6 and f1 == pytest.approx(1.0)


def test_collect_samples_visits_tips_negatives_proposals_and_randoms(tmp_path):
    import cv2
    from suturekit.plugins.detectors.labels import LabelledImage

    rng = np.random.default_rng(0)
    labelled = []
    for k in range(2):
        path = tmp_path / f"img{k}.png"
        cv2.imwrite(str(path), rng.integers(0, 256, (120, 160, 3), dtype=np.uint8))
        labelled.append(LabelledImage(path, np.array([[40.0 + k, 50.0]]), group=f"g{k}",
                                      negatives=np.array([[100.0, 60.0]])))
    samples = rt.collect_samples(labelled, lambda image: np.array([[80.0, 30.0, 0.9]]), randoms=2, seed=0)
    per_image = 1 + 1 + 1 + 2  # tip, negative, proposal, random points
    assert len(samples.kinds) == 2 * per_image
    assert sorted(np.unique(samples.kinds)) == [0, 1, 2, 3]
    assert list(samples.groups) == ["g0"] * per_image + ["g1"] * per_image
    tips = samples.kinds == 0
    assert np.allclose(samples.tip_offsets[tips], 0.0)  # a tip's patch is centred on it


def _one_line(tmp_path):
    """A labelled image of one dark line (its tip at (40, 60)), its samples without extra
    kinds, and the grey the detector's line map sees."""
    import cv2
    from suturekit.framework.imageops import to_gray
    from suturekit.plugins.detectors.labels import LabelledImage
    from suturekit.plugins.detectors.lstm import image_to_float

    image = np.full((200, 300, 3), 200, np.uint8)
    cv2.line(image, (40, 60), (250, 140), (40, 40, 40), 5)  # one dark line: two ends
    path = tmp_path / "img.png"
    cv2.imwrite(str(path), image)
    labelled = [LabelledImage(path, np.array([[40.0, 60.0]]), group="g", negatives=np.zeros((0, 2)))]
    return labelled, rt.collect_samples(labelled, None, randoms=1, seed=0), to_gray(image_to_float(cv2.imread(str(path)), 3))


def test_collect_samples_with_line_ends_learns_from_the_lines_ends_too(tmp_path):
    from suturekit.plugins.detectors.ridge_ends import ridge_end_points

    labelled, plain, gray = _one_line(tmp_path)
    more = rt.collect_samples(labelled, None, randoms=1, seed=0, line_ends=True)
    ends = ridge_end_points(gray)
    line_end = rt.KINDS.index("line_end")
    assert len(ends) >= 2 and np.sum(plain.kinds == line_end) == 0
    assert np.sum(more.kinds == line_end) == len(ends)  # the line's ends (and a spur's), a kind of their own
    assert np.array_equal(np.bincount(plain.kinds), np.bincount(more.kinds[more.kinds != line_end]))  # the rest as without
    capped = rt.collect_samples(labelled, None, randoms=1, seed=0, line_ends=True, max_line_ends=1)
    assert np.sum(capped.kinds == line_end) == 1 and np.array_equal(capped.kinds[capped.kinds != line_end], plain.kinds)
    # the end at the tip is near it (a positive for the refiner), the other end far from it
    near = np.sort(np.hypot(*more.tip_offsets[more.kinds == line_end].T))
    assert near[0] < 15 and near[-1] > 100


def test_collect_samples_with_thread_points_learns_from_the_points_along_the_longest_line(tmp_path):
    from suturekit.plugins.detectors.ridge_ends import thread_path_points

    labelled, plain, gray = _one_line(tmp_path)
    more = rt.collect_samples(labelled, None, randoms=1, seed=0, thread_points=True)
    points = thread_path_points(gray)
    kind = rt.KINDS.index("thread_point")
    assert len(points) >= 4 and np.sum(more.kinds == kind) == len(points)
    assert np.array_equal(more.kinds[more.kinds != kind], plain.kinds)  # the rest as without
    near = np.sort(np.hypot(*more.tip_offsets[more.kinds == kind].T))
    assert near[0] < 15 and near[-1] > 100  # points by the tip (the refiner moves to it) and at the other end
    p = rt.other_patch_p(more.kinds, rt.RefinerConfig(thread_point_weight=3.0))
    assert np.isclose(p[more.kinds == kind].sum(), 3 / (1 + 3))  # no other ends nor proposals given: randoms 1


def test_each_kind_of_other_patch_gets_its_weights_share_whatever_its_count():
    kinds = np.array([1] * 10 + [2] * 5 + [3] * 2 + [4] * 80)  # the line ends outnumber the rest
    p = rt.other_patch_p(kinds, rt.RefinerConfig(other_weights=(2.0, 2.0, 1.0), line_end_weight=1.0))
    shares = [p[kinds == k].sum() for k in (1, 2, 3, 4)]
    assert np.allclose(shares, [2 / 6, 2 / 6, 1 / 6, 1 / 6]) and np.isclose(p.sum(), 1.0)
    assert np.allclose(p[kinds == 4], p[kinds == 4][0])  # alike within a kind
    # without line ends the shares are those of the three other kinds alone
    p = rt.other_patch_p(kinds[kinds != 4], rt.RefinerConfig())
    assert np.allclose([p[kinds[kinds != 4] == k].sum() for k in (1, 2, 3)], [0.4, 0.4, 0.2])


# ------------------------------------------------------------------------------ two-scale refiner
def test_shrink_maps_points_to_the_shrunk_pixels():
    from suturekit.plugins.detectors.refiner import CONTEXT_SCALE, shrink, to_shrunk_pixels

    image = np.zeros((121, 161), np.float32)
    image[60:62, 100:102] = 1.0  # a 2x2 dot centred at (100.5, 60.5)
    small = shrink(image)
    assert small.shape == (round(121 / CONTEXT_SCALE), round(161 / CONTEXT_SCALE))
    assert small.sum() == pytest.approx(image.sum() / CONTEXT_SCALE ** 2, rel=0.05)  # area averaging keeps the mass
    ys, xs = np.mgrid[:small.shape[0], :small.shape[1]]
    centroid = np.array([(xs * small).sum(), (ys * small).sum()]) / small.sum()
    assert np.allclose(to_shrunk_pixels([[100.5, 60.5]], image.shape, small.shape)[0], centroid, atol=0.3)


def test_two_scale_patches_stack_the_full_and_the_shrunk_patch():
    from suturekit.plugins.detectors.refiner import shrink, to_shrunk_pixels, two_scale_patches

    rng = np.random.default_rng(4)
    image = rng.random((200, 260, 3)).astype(np.float32)
    small = shrink(image)
    centres = np.array([[120.0, 90.0], [30.5, 170.25]])
    patches = two_scale_patches(image, small, centres)
    assert patches.shape == (2, PATCH_PX, PATCH_PX, 6)
    assert np.allclose(patches[..., :3], extract_patches(image, centres))
    assert np.allclose(patches[..., 3:], extract_patches(small, to_shrunk_pixels(centres, image.shape, small.shape)))
    grey = two_scale_patches(image[..., 0], shrink(image[..., 0]), centres)
    assert grey.shape == (2, PATCH_PX, PATCH_PX, 2)


def test_two_scale_batch_targets_follow_the_augmentation_in_both_scales():
    from suturekit.plugins.detectors.refiner import CONTEXT_SCALE

    offsets = [[0.5, 0.5], [8.5, -5.5], [-10.5, 3.5], [4.5, 12.5]] * 4
    samples = _dot_samples(offsets)
    # the shrunk context: the same dot at half the offset
    samples.shrunk_contexts = _dot_samples(np.asarray(offsets) / CONTEXT_SCALE).contexts
    config = rt.RefinerConfig(tip_shift_px=10.0, scales=2)
    patches, targets = rt.make_patch_batch(samples, range(len(offsets)), np.random.default_rng(3), config)
    assert patches.shape == (len(offsets), 6, PATCH_PX, PATCH_PX)
    centre = (PATCH_PX - 1) / 2
    for patch, target in zip(patches.numpy(), targets.numpy()):
        for channels, scale in ((slice(0, 3), 1), (slice(3, 6), CONTEXT_SCALE)):
            brightness = patch[channels].mean(axis=0)
            y, x = np.unravel_index(np.argmax(brightness), brightness.shape)
            assert np.hypot(x - (centre + target[0] / scale), y - (centre + target[1] / scale)) <= 2.0


def test_two_scale_refiner_trains_exports_and_refines(tmp_path):
    from suturekit.plugins.detectors.refiner import CONTEXT_SCALE

    rng = np.random.default_rng(0)
    offsets = rng.uniform(-12, 12, size=(32, 2))
    samples = _dot_samples(offsets)
    samples.shrunk_contexts = _dot_samples(offsets / CONTEXT_SCALE).contexts
    config = rt.RefinerConfig(epochs=1, samples_per_epoch=32 * 4, batch_size=32, scales=2)
    torch.set_num_threads(1)
    net = rt.train_refiner(samples, config)
    assert net.config["in_channels"] == 6
    path = rt.export_refiner(net, tmp_path / "two.onnx", scales=2)
    refiner = TipRefiner(path)
    assert refiner.scales == 2 and refiner.channels == 3 and refiner.metadata["input.scales"] == "2"
    assert refiner.context_scale == CONTEXT_SCALE
    x = np.random.default_rng(2).normal(size=(3, 6, PATCH_PX, PATCH_PX)).astype(np.float32)
    logit, offset = refiner.session.run(None, {refiner.input_name: x})
    with torch.no_grad():
        t_logit, t_offset = net(torch.from_numpy(x))
    assert np.abs(logit - t_logit.numpy()).max() <= 1e-4 and np.abs(offset - t_offset.numpy()).max() <= 1e-4
    out = refiner.refine(np.full((120, 160, 3), 0.2, np.float32), np.array([[50.0, 60.0, 0.9], [100.0, 40.0, 0.5]]))
    assert out.shape == (2, 3) and np.all(np.diff(out[:, 2]) <= 0)
    with pytest.raises(ValueError, match="shrunk contexts"):
        rt.train_refiner(_dot_samples(offsets), config)  # no shrunk contexts for a two-scale refiner
    # a one-scale file is still read as one
    single = rt.export_refiner(net.__class__(3, rt.REACH_PX).eval(), tmp_path / "one.onnx")
    assert TipRefiner(single).scales == 1


def test_collect_samples_with_two_scales_keeps_shrunk_contexts(tmp_path):
    import cv2
    from suturekit.plugins.detectors.labels import LabelledImage
    from suturekit.plugins.detectors.refiner import shrink, to_shrunk_pixels

    rng = np.random.default_rng(0)
    path = tmp_path / "img.png"
    raw = rng.integers(0, 256, (120, 160, 3), dtype=np.uint8)
    cv2.imwrite(str(path), raw)
    labelled = [LabelledImage(path, np.array([[40.0, 50.0]]), group="g", negatives=np.array([[100.0, 60.0]]))]
    samples = rt.collect_samples(labelled, None, randoms=1, seed=0, scales=2)
    assert samples.shrunk_contexts is not None and samples.shrunk_contexts.shape == samples.contexts.shape
    small = shrink(raw.astype(np.float32) / 255.0)
    c = rt.CONTEXT_PX // 2  # the context's centre lies between its pixels c - 1 and c
    x, y = to_shrunk_pixels([[40.0, 50.0]], raw.shape, small.shape)[0]
    tip = np.flatnonzero(samples.kinds == 0)[0]
    # the context's central 2x2 pixels interpolate the shrunk image around the tip's place
    expected = cv2.getRectSubPix(small, (4, 4), (float(x), float(y))) * 255
    assert np.allclose(samples.shrunk_contexts[tip, c - 2:c + 2, c - 2:c + 2], expected, atol=2)
    assert rt.collect_samples(labelled, None, randoms=1, seed=0).shrunk_contexts is None


def test_weigh_by_prior_lowers_the_odds_of_unlikely_proposals():
    from suturekit.plugins.detectors.refiner import weigh_by_prior

    p = np.array([0.9, 0.9, 0.5, 0.2])
    prior = np.array([1.0, 0.01, 0.5, 0.9])
    assert np.allclose(weigh_by_prior(p, prior, 0.0), p)
    weighed = weigh_by_prior(p, prior, 0.5)
    assert weighed[0] == pytest.approx(0.9)  # a certain proposal keeps its probability
    # log-odds move by weight * log(prior): 0.9 -> logit 2.197 - 0.5 * 4.605
    assert weighed[1] == pytest.approx(1 / (1 + np.exp(-(np.log(9) + 0.5 * np.log(0.01)))))
    assert np.all(weighed <= p + 1e-12) and weighed[1] < 0.5 < p[1]
    assert np.all(np.isfinite(weigh_by_prior(p, np.zeros(4), 1.0)))  # a zero prior does not blow up


def test_refine_weighs_by_the_candidates_own_confidence(trained):
    from suturekit.plugins.detectors.refiner import weigh_by_prior

    _, path, _, _ = trained
    refiner = TipRefiner(path)
    image = np.random.default_rng(5).random((120, 160, 3)).astype(np.float32)
    candidates = np.array([[50.0, 60.0, 0.9], [100.0, 40.0, 0.02], [30.0, 90.0, 0.5]])
    # each candidate's looks are its own: refined alone, it moves to the same point
    alone = np.vstack([refiner.refine(image, candidates[i:i + 1]) for i in range(len(candidates))])
    expected = np.column_stack([alone[:, :2], weigh_by_prior(alone[:, 2], candidates[:, 2], 0.7)])
    expected = expected[np.argsort(-expected[:, 2], kind="stable")]
    weighed = refiner.refine(image, candidates, prior_weight=0.7)
    assert np.allclose(weighed, expected, atol=1e-5)
    assert np.allclose(np.sort(refiner.refine(image, candidates)[:, 2]), np.sort(alone[:, 2]), atol=1e-6)


@pytest.mark.parametrize("extra, needle", [
    (["--line-ends"], "--line-ends goes with --refiner"),
    (["--refiner", "--line-ends", "--line-end-weight", "-1"], "--line-end-weight must be a finite number >= 0"),
    (["--refiner", "--line-ends", "--line-end-weight", "nan"], "--line-end-weight must be a finite number >= 0"),
    (["--refiner", "--line-ends", "--max-line-ends", "-2"], "--max-line-ends must be >= 0"),
    (["--negative-weight", "2"], "--negative-weight goes with --refiner"),
    (["--thread-points"], "--thread-points goes with --refiner"),
    (["--refiner", "--thread-points", "--thread-point-weight", "-1"], "--thread-point-weight must be a finite number >= 0"),
    (["--refiner", "--negative-weight", "-1"], "--negative-weight must be a finite number >= 0"),
    (["--refiner", "--negative-weight", "inf"], "--negative-weight must be a finite number >= 0"),
    (["--context-scale", "6"], "--context-scale goes with --refiner"),
    (["--refiner", "--context-scale", "1"], "--context-scale must be a number above 1 and at most 16"),
    (["--refiner", "--context-scale", "nan"], "--context-scale must be a number above 1 and at most 16"),
])
def test_bad_line_end_options_are_one_line_usage_errors(tmp_path, capsys, extra, needle):
    from suturekit.framework.cli import main

    (tmp_path / "data").mkdir()
    code = main(["train", "--data", str(tmp_path / "data"), "--out", str(tmp_path / "m.onnx"), *extra])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and needle in err[0], err
    assert not (tmp_path / "m.onnx").exists()


def test_negative_weight_reaches_the_refiner_config(tmp_path, monkeypatch):
    import suturekit.plugins.detectors.refiner_training as rt
    from suturekit.framework.cli import main
    from suturekit.plugins.detectors.refiner import CONTEXT_SCALE

    seen = {}
    monkeypatch.setattr(rt, "train_refiner_from_folder", lambda data, out, proposals, config, **kw: seen.setdefault("config", config))
    (tmp_path / "data").mkdir()
    args = ["train", "--refiner", "--data", str(tmp_path / "data"), "--out", str(tmp_path / "m.onnx")]
    assert main([*args, "--negative-weight", "4"]) == 0
    assert seen.pop("config").other_weights == (4.0, 2.0, 1.0)
    assert main(args) == 0
    assert seen.pop("config").other_weights == rt.RefinerConfig().other_weights == (2.0, 2.0, 1.0)
    assert main([*args, "--thread-points", "--thread-point-weight", "2.5"]) == 0
    config = seen.pop("config")
    assert config.thread_points and config.thread_point_weight == 2.5
    assert main(args) == 0
    assert not seen["config"].thread_points and seen.pop("config").context_scale == CONTEXT_SCALE == 3
    assert main([*args, "--context-scale", "6"]) == 0
    assert seen.pop("config").context_scale == 6.0
