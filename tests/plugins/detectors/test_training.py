"""Training the LSTM tip detector: the Hungarian loss, a few steps that lower it, checkpoints,
resume, determinism, the ONNX export and the label formats."""
from __future__ import annotations

import json

import numpy as np
import pytest

torch = pytest.importorskip("torch")  # the [train] extra; installed in dev and CI

from suturekit.framework.errors import UsageError
from suturekit.plugins.detectors import training
from suturekit.plugins.detectors.labels import find_labelled_images
from suturekit.plugins.detectors.lstm import load_session
from suturekit.plugins.detectors.model import TipNet


@pytest.fixture(autouse=True)
def _one_thread():
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


@pytest.fixture(scope="module")
def tiny_images():
    """Six 640x480 fake images with one tip each, as `TipImages`."""
    from helpers.fake_tips import fake_tip_image

    images, tips = [], []
    for i in range(6):
        left, _, tip = fake_tip_image(np.random.default_rng(i), (640, 480), ("light", "dark", "tissue")[i % 3])
        images.append(left)
        tips.append(tip[None])
    return training.TipImages(np.stack(images), tips, [(640, 480)] * 6, ["fake"] * 6)


# ------------------------------------------------------------------------------ the loss pieces
def test_cell_truths_assigns_a_tip_to_its_cell_and_near_neighbours():
    tip = np.array([[32 * 5 + 15.5, 32 * 7 + 15.5]])  # the centre of cell (row 7, col 5)
    cells = training.cell_truths(tip, margin=0.75)
    assert set(cells) == {(7, 5)}
    assert np.allclose(cells[(7, 5)], [[0.0, 0.0]])
    corner = np.array([[32 * 5 - 0.5, 32 * 7 - 0.5]])  # the corner shared by four cells
    cells = training.cell_truths(corner, margin=0.75)
    assert set(cells) == {(6, 4), (6, 5), (7, 4), (7, 5)}
    assert np.allclose(cells[(7, 5)], [[-0.5, -0.5]])
    assert training.cell_truths(corner, margin=0.4) == {}  # farther than 0.4 cells from every centre


def test_match_cell_prefers_the_earliest_overlapping_step():
    truth = np.array([[0.1, 0.0]])
    # step 0 is far off, steps 1 and 2 overlap; step 2 is closer but step 1 comes first
    predicted = np.array([[0.9, 0.9], [0.2, 0.1], [0.1, 0.0]])
    assert training.match_cell(truth, predicted) == [(0, 1)]
    # nothing overlaps: the first step takes it
    assert training.match_cell(truth, np.array([[2.0, 2.0], [3.0, 3.0], [0.9, 0.9]])) == [(0, 0)]
    # two truths, two overlapping steps: each its own
    pairs = training.match_cell(np.array([[0.0, 0.0], [0.45, 0.45]]), np.array([[0.44, 0.44], [0.01, 0.0], [0.0, 0.0]]))
    assert sorted(pairs) == [(0, 1), (1, 0)]


def test_hungarian_loss_labels_the_matched_step_only():
    logits = torch.full((1, 3, 15, 20), -3.0, requires_grad=True)
    offsets = torch.zeros((1, 3, 15, 20, 2), requires_grad=True)
    tip = np.array([[32 * 5 + 15.5 + 3.2, 32 * 7 + 15.5]])  # 0.1 cell right of a centre
    loss, parts = training.hungarian_loss(logits, offsets, [tip], training.LossWeights(assign_margin=0.4))
    loss.backward()
    assert parts["matched"] == 1
    assert parts["position"] == pytest.approx(0.1, abs=1e-6)
    grad = logits.grad[0]
    assert grad[0, 7, 5] < 0  # the matched step is pushed up
    assert grad[1, 7, 5] > 0 and grad[0, 0, 0] > 0  # everything else down
    assert offsets.grad[0, 0, 7, 5, 0] < 0 and offsets.grad[0, 1, 7, 5].abs().sum() == 0


# ---------------------------------------------------------------------------------- training
def test_a_few_steps_lower_the_loss(tiny_images):
    net = training.build_model(training.TrainConfig(seed=0))
    optimizer = torch.optim.RMSprop(net.parameters(), lr=1e-3, eps=1e-6)
    images, tips = training.make_batch(tiny_images, range(6), seed=0, epoch=0, crop=(256, 192), tip_fraction=1.0)
    assert all(len(t) == 1 for t in tips)
    losses = []
    for step in range(20):
        for group in optimizer.param_groups:
            group["lr"] = 1e-3 * min(1.0, (step + 1) / 4)
        logits, offsets, coarse_logits, coarse = net(images)
        loss, _ = training.hungarian_loss(logits, offsets, tips, coarse=coarse, coarse_logits=coarse_logits)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        losses.append(loss.item())
    # the loss of a single step is noisy (RMSprop on six images): the last four steps on average
    assert np.mean(losses[-4:]) < 0.5 * losses[0]


def _tiny_config(**kw):
    return training.TrainConfig(epochs=2, full_epochs=1, batch_size=3, warmup_steps=2, **kw)


def _weights(net):
    return torch.cat([p.detach().flatten() for p in net.state_dict().values() if p.dtype.is_floating_point])


def test_training_is_deterministic_and_resume_continues_exactly(tiny_images, tmp_path):
    straight, history = training.train(tiny_images, _tiny_config(seed=5), checkpoint=tmp_path / "a.ckpt", progress=False)
    again, _ = training.train(tiny_images, _tiny_config(seed=5), progress=False)
    assert torch.equal(_weights(straight), _weights(again))
    other, _ = training.train(tiny_images, _tiny_config(seed=6), progress=False)
    assert not torch.equal(_weights(straight), _weights(other))

    # interrupted after the first epoch, then resumed
    training.train(tiny_images, _tiny_config(seed=5), checkpoint=tmp_path / "b.ckpt", progress=False, until_epoch=1)
    state = training.load_checkpoint(tmp_path / "b.ckpt")
    assert state["epoch"] == 1 and {"model", "optimizer", "torch_rng", "numpy_rng", "config"} <= set(state)
    resumed, result = training.train(tiny_images, _tiny_config(seed=5), resume=tmp_path / "b.ckpt", progress=False)
    assert torch.allclose(_weights(resumed), _weights(straight), atol=1e-6)
    assert [h["epoch"] for h in result["history"]] == [1, 2]
    assert len(history["history"]) == 2


def test_bad_checkpoint_is_a_usage_error(tmp_path):
    with pytest.raises(UsageError, match="not found"):
        training.load_checkpoint(tmp_path / "missing.ckpt")
    (tmp_path / "junk.ckpt").write_bytes(b"not a checkpoint")
    with pytest.raises(UsageError, match="checkpoint"):
        training.load_checkpoint(tmp_path / "junk.ckpt")


def test_onnx_matches_torch(tmp_path):
    torch.manual_seed(1)
    net = TipNet(in_channels=3).eval()
    with torch.no_grad():  # non-trivial BatchNorm statistics
        for module in net.modules():
            if isinstance(module, torch.nn.BatchNorm2d):
                module.running_mean.uniform_(-0.2, 0.2)
                module.running_var.uniform_(0.5, 1.5)
    path = training.export_onnx(net, tmp_path / "m.onnx", {"seed": 1})
    session, channels, metadata = load_session(path)
    assert channels == 3 and metadata["format"] == "suturekit.lstm-tip/1" and metadata["model.steps"] == "3"
    x = torch.randn(2, 3, 480, 640)
    confidence, position = training.predict_batch(net, x)
    onnx_conf, onnx_pos = session.run(None, {"image": x.numpy()})
    assert onnx_conf.shape == (2, 3, 15, 20) and onnx_pos.shape == (2, 3, 15, 20, 2)
    assert np.abs(onnx_conf - confidence).max() <= 1e-4
    assert np.abs(onnx_pos - position).max() <= 1e-4 * 32  # pixels: 1e-4 of a cell
    import onnx

    assert max(op.version for op in onnx.load(str(path)).opset_import if op.domain in ("", "ai.onnx")) >= 17


def test_crops_visit_tips_and_hard_negatives():
    tips, negatives = np.array([[100.0, 100.0]]), np.array([[500.0, 400.0]])
    counts = {"tip": 0, "negative": 0}
    for seed in range(1000):
        x0, y0 = training.crop_window(tips, (256, 192), np.random.default_rng(seed), 0.5, negatives, 0.3)
        assert 0 <= x0 <= 640 - 256 and 0 <= y0 <= 480 - 192
        counts["tip"] += x0 + 8 <= 100 <= x0 + 248 and y0 + 8 <= 100 <= y0 + 184
        counts["negative"] += x0 + 8 <= 500 <= x0 + 248 and y0 + 8 <= 400 <= y0 + 184
    # 50 % placed on the tip, 30 % on the negative, 20 % anywhere (which sometimes holds either)
    assert 0.46 * 1000 <= counts["tip"] <= 0.60 * 1000
    assert 0.26 * 1000 <= counts["negative"] <= 0.40 * 1000


def test_augment_moves_tips_with_the_image():
    from helpers.fake_tips import fake_tip_image

    left, _, tip = fake_tip_image(np.random.default_rng(4), (640, 480), "light")
    kept = 0
    for seed in range(8):
        for crop in (None, (256, 192)):
            image, tips, (_, std) = training.augment(left, tip[None], np.random.default_rng(seed), crop)
            assert image.dtype == np.float32 and image.shape == ((480, 640, 3) if crop is None else (192, 256, 3))
            assert 0.0 <= image.min() and image.max() <= 1.0 and std > 0
            if len(tips):  # the thread's dark pixels are still there, at the moved tip
                kept += 1
                x, y = np.round(tips[0]).astype(int)
                patch = image[max(0, y - 3): y + 4, max(0, x - 3): x + 4].mean(axis=2)
                assert patch.min() < np.median(image) - 0.1
    assert kept >= 8


def test_cropped_statistics_estimate_the_whole_image():
    from helpers.fake_tips import fake_tip_image

    left, _, tip = fake_tip_image(np.random.default_rng(5), (640, 480), "tissue")
    for seed in range(5):
        # the same draws with and without a crop: the crop's estimate of the whole image's
        # mean and deviation is close to the whole augmented image's own
        _, _, (mean, std) = training.augment(left, tip[None], np.random.default_rng(seed), (256, 192))
        _, _, (full_mean, full_std) = training.augment(left, tip[None], np.random.default_rng(seed), None)
        assert mean == pytest.approx(full_mean, abs=0.01) and std == pytest.approx(full_std, rel=0.1)


# -------------------------------------------------------------------------------------- labels
def test_labels_json_boxes_become_tips(tmp_path):
    import cv2

    cv2.imwrite(str(tmp_path / "a.png"), np.zeros((48, 64, 3), np.uint8))
    cv2.imwrite(str(tmp_path / "b.png"), np.zeros((48, 64, 3), np.uint8))
    labels = [{"image": "a.png", "boxes": [[10, 20, 42, 52], [0, 0, 2, 4]]},
              {"image": "b.png", "boxes": [], "negatives": [[5, 6]]}]
    (tmp_path / "labels.json").write_text(json.dumps(labels))
    found = find_labelled_images(tmp_path)
    assert [p.path.name for p in found] == ["a.png", "b.png"]
    assert np.allclose(found[0].tips, [[26, 36], [1, 2]]) and found[1].tips.shape == (0, 2)
    assert found[0].negatives.shape == (0, 2) and np.allclose(found[1].negatives, [[5, 6]])


@pytest.mark.parametrize("labels, message", [
    ({"image": "a.png"}, "JSON list"),
    ([{"image": "a.png"}], "boxes"),
    ([{"image": "missing.png", "boxes": []}], "not found"),
    ([{"image": "a.png", "boxes": [[1, 2, 3]]}], r"\[x0, y0, x1, y1\]"),
    ([{"image": "a.png", "boxes": [[5, 5, 1, 1]]}], "x1 < x0"),
])
def test_bad_labels_are_one_line_usage_errors(tmp_path, labels, message):
    import cv2

    cv2.imwrite(str(tmp_path / "a.png"), np.zeros((8, 8), np.uint8))
    (tmp_path / "labels.json").write_text(json.dumps(labels))
    with pytest.raises(UsageError, match=message):
        find_labelled_images(tmp_path)


def test_rectified_views_carry_their_tips(tmp_path):
    from suturekit.framework.synth import generate_scene, write_scene

    write_scene(generate_scene(3, "light", None, (640, 480)), tmp_path / "scene")
    labelled = find_labelled_images(tmp_path / "scene", rectified=True)
    assert [(item.path.name, item.rectify is not None) for item in labelled] == [
        ("left.png", False), ("left.png", True), ("right.png", False), ("right.png", True)]
    data = training.load_tip_images(labelled, channels=3)
    for i in range(4):
        image = data.images[i].astype(np.float32).mean(axis=2)
        x, y = np.round(data.tips[i][0]).astype(int)
        # the dark thread ends at the tip in the rectified images too
        assert image[y - 2: y + 3, x - 2: x + 3].min() < np.median(image) - 40
    assert not np.allclose(data.tips[0], data.tips[1], atol=1.0)  # rectifying moved it


def test_per_image_json_and_scene_folders(tmp_path):
    import cv2
    from helpers.fake_tips import write_fake_scenes

    cv2.imwrite(str(tmp_path / "x.png"), np.zeros((8, 8), np.uint8))
    (tmp_path / "x.json").write_text(json.dumps({"boxes": [[0, 0, 4, 4]]}))
    assert np.allclose(find_labelled_images(tmp_path)[0].tips, [[2, 2]])
    write_fake_scenes(tmp_path / "scenes", 2, seed=0, size=(160, 120))
    found = find_labelled_images(tmp_path / "scenes")
    assert [(p.path.parent.name, p.path.name) for p in found] == [
        ("scene_0000", "left.png"), ("scene_0000", "right.png"), ("scene_0001", "left.png"), ("scene_0001", "right.png")]
    (tmp_path / "empty").mkdir()
    with pytest.raises(UsageError, match="no labelled images"):
        find_labelled_images(tmp_path / "empty")
    with pytest.raises(UsageError, match="no such data folder"):
        find_labelled_images(tmp_path / "missing")
