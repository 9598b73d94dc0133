"""Every scenario renders, frames the whole thread in both views, and writes the truth the
contract describes."""
from __future__ import annotations

import numpy as np
import pytest
from suturekit.framework.errors import UsageError
from suturekit.framework.synth import SCENARIOS, TRUTH_SCHEMA, generate_scene, layout_scene
from suturekit.framework.synth.scene import frame_margin_px

SMALL = (320, 180)


def test_the_paper_scenarios_exist():
    assert SCENARIOS == ("light", "dark", "noise", "tissue", "porcine", "porcine-dim", "porcine-bright")


@pytest.mark.parametrize("scenario", SCENARIOS)
def test_every_scenario_renders(scenario):
    scene = generate_scene(7, scenario, size=SMALL)
    for image in (scene.left, scene.right):
        assert image.shape == (SMALL[1], SMALL[0], 3) and image.dtype == np.uint8
        assert image.std() > 2.0  # not a blank frame
    truth = scene.truth
    assert truth["schema"] == TRUTH_SCHEMA and truth["scenario"] == scenario and truth["seed"] == 7
    assert 0.3 <= truth["diameter_mm"] <= 0.6
    assert truth["length_mm"] in (50.0, 80.0, 100.0)
    for view in ("left", "right"):
        x0, y0, x1, y1 = truth[view]["tip_box_640x480"]
        assert 0 <= x0 < x1 <= 639 and 0 <= y0 < y1 <= 479
        assert x1 - x0 <= 32 and y1 - y0 <= 32


def test_thread_is_drawn_where_the_truth_says():
    scene = generate_scene(3, "light", size=(640, 360), thread_colour="black")
    grey = scene.left.astype(np.float32).mean(axis=2)
    line = np.rint(np.asarray(scene.truth["left"]["centerline_px"])).astype(int)
    on_thread = grey[line[:, 1], line[:, 0]]
    assert np.median(on_thread) < np.median(grey) - 40


def test_whole_thread_stays_inside_both_frames():
    for size in ((1280, 720), (1920, 1080), (640, 360)):
        margin = frame_margin_px(size)
        for seed in range(12):
            for scenario in ("light", "porcine"):
                layout = layout_scene(seed, scenario, length_mm=(50.0, 80.0, 100.0)[seed % 3], size=size)
                truth = layout.truth()
                for view in ("left", "right"):
                    px = np.asarray(truth[view]["centerline_px"])
                    assert px.min() >= margin - 1e-6
                    assert px[:, 0].max() <= size[0] - 1 - margin + 1e-6
                    assert px[:, 1].max() <= size[1] - 1 - margin + 1e-6


def test_thread_does_not_cross_itself_in_the_images():
    for seed in range(10):
        layout = layout_scene(seed, "tissue", size=(1280, 720))
        truth = layout.truth()
        for view in ("left", "right"):
            px = np.asarray(truth[view]["centerline_px"])[::4]  # 1 mm apart
            d = np.linalg.norm(px[:, None] - px[None], axis=-1)
            far = np.abs(np.arange(len(px))[:, None] - np.arange(len(px))[None]) > 40  # 10 mm along it
            assert d[far].min() > 3.0


def test_colour_and_length_arguments():
    layout = layout_scene(2, "porcine", length_mm=72.5, size=SMALL, thread_colour="white")
    assert layout.truth()["thread_colour"] == "white" and layout.truth()["length_mm"] == 72.5
    with pytest.raises(UsageError, match="scenarios: light, dark"):
        layout_scene(0, "porcin")
    with pytest.raises(UsageError, match="colours"):
        layout_scene(0, "light", thread_colour="red")
    with pytest.raises(UsageError, match="length"):
        layout_scene(0, "light", length_mm=1.0)
    with pytest.raises(UsageError, match="size"):
        layout_scene(0, "light", size=(10, 10))
