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
    config = rt.RefinerConfig(tip_shift_px=10.0)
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
    config = rt.RefinerConfig(epochs=1, samples_per_epoch=32 * 30, batch_size=32, lr=2e-3)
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
