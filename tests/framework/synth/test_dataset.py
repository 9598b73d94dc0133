"""Writing scenes and data sets: files, names, seeds, cycling, determinism, atomic writes."""
from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
from suturekit.framework.calibration import load_calibration
from suturekit.framework.errors import UsageError
from suturekit.framework.synth import (
    SCENARIOS,
    generate_dataset,
    generate_scene,
    scene_seed,
    write_scene,
)

SMALL = (256, 144)
FILES = ("left.png", "right.png", "stereo.yml", "truth.json")


def _bytes(folder):
    return {name: (folder / name).read_bytes() for name in FILES}


def test_same_seed_gives_identical_bytes(tmp_path):
    a = generate_dataset(tmp_path / "a", 2, 5, scenarios=["porcine", "noise"], size=SMALL)
    b = generate_dataset(tmp_path / "b", 2, 5, scenarios=["porcine", "noise"], size=SMALL)
    for fa, fb in zip(a, b):
        assert _bytes(fa) == _bytes(fb)
    c = generate_dataset(tmp_path / "c", 1, 6, scenarios=["porcine"], size=SMALL)
    assert _bytes(c[0])["left.png"] != _bytes(a[0])["left.png"]


def test_dataset_names_seeds_and_cycles(tmp_path):
    folders = generate_dataset(tmp_path, 3, 11, scenarios=["dark", "tissue"], lengths_mm=[50.0, 64.0], size=SMALL)
    assert [f.name for f in folders] == ["0000-dark", "0001-tissue", "0002-dark"]
    for i, folder in enumerate(folders):
        assert sorted(p.name for p in folder.iterdir()) == sorted(FILES)
        truth = json.loads((folder / "truth.json").read_text())
        assert truth["seed"] == scene_seed(11, i)
        assert truth["length_mm"] == [50.0, 64.0][i % 2]
        image = cv2.imread(str(folder / "left.png"))
        assert image.shape == (SMALL[1], SMALL[0], 3)
        calib = load_calibration(folder / "stereo.yml")
        assert calib.image_size == SMALL and calib.T[0, 0] < 0
    # nothing temporary is left behind
    assert sorted(p.name for p in tmp_path.iterdir()) == [f.name for f in folders]
    # a scene regenerates from the seed its truth records
    scene = generate_scene(truth["seed"], truth["scenario"], truth["length_mm"], SMALL)
    assert np.array_equal(scene.left, cv2.imread(str(folders[-1] / "left.png")))


def test_default_scenarios_cycle_through_all():
    names = [SCENARIOS[i % len(SCENARIOS)] for i in range(9)]
    assert names[:7] == list(SCENARIOS) and names[7] == SCENARIOS[0]
    assert len({scene_seed(0, i) for i in range(100)}) == 100
    assert scene_seed(1, 0) != scene_seed(0, 1)


def test_write_scene_replaces_and_round_trips(tmp_path):
    scene = generate_scene(1, "light", size=SMALL)
    folder = write_scene(scene, tmp_path / "scene")
    write_scene(generate_scene(2, "light", size=SMALL), folder)  # replace in place
    truth = json.loads((folder / "truth.json").read_text())
    assert truth["seed"] == 2
    assert sorted(p.name for p in tmp_path.iterdir()) == ["scene"]
    calib = load_calibration(folder / "stereo.yml")
    np.testing.assert_allclose(calib.K1, generate_scene(2, "light", size=SMALL).calibration.K1)


def test_bad_dataset_arguments(tmp_path):
    with pytest.raises(UsageError, match="scenarios: light"):
        generate_dataset(tmp_path, 1, 0, scenarios=["nope"], size=SMALL)
    with pytest.raises(UsageError, match="at least 1"):
        generate_dataset(tmp_path, 0, 0, size=SMALL)
    assert not any(tmp_path.iterdir())


def test_workers_give_the_same_bytes(tmp_path):
    from suturekit.framework.synth import generate_dataset

    one = generate_dataset(tmp_path / "one", 2, seed=3, scenarios=["light", "noise"], size=(320, 180))
    two = generate_dataset(tmp_path / "two", 2, seed=3, scenarios=["light", "noise"], size=(320, 180), workers=2)
    assert [p.name for p in one] == [p.name for p in two]
    for a, b in zip(one, two):
        for name in ("left.png", "right.png", "stereo.yml", "truth.json"):
            assert (a / name).read_bytes() == (b / name).read_bytes()
