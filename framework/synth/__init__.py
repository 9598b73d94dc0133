"""Synthetic stereo suture scenes with exact ground truth (``suturekit synth``).

No public data gives calibrated stereo photographs of sutures with exact 3D truth, so we render
them: a distorted, converging stereo rig over a textured tissue heightfield with a thread of
exact arc length draped on it, after the experiments of Lu et al. (IEEE T-ASE 2020, Sec. V).

    from suturekit.framework.synth import generate_scene, write_scene
    scene = generate_scene(seed=7, scenario="porcine", length_mm=80)
    write_scene(scene, "out/0007-porcine")
"""
from __future__ import annotations

from .dataset import generate_dataset, scene_seed, write_scene
from .scenarios import SCENARIOS
from .scene import TRUTH_SCHEMA, Layout, Scene, generate_scene, layout_scene, render_layout

__all__ = [
    "SCENARIOS",
    "TRUTH_SCHEMA",
    "Layout",
    "Scene",
    "generate_dataset",
    "generate_scene",
    "layout_scene",
    "render_layout",
    "scene_seed",
    "write_scene",
]
