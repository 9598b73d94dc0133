"""Small, exact plugins of every kind, for testing the framework without the algorithms.

The scene they assume: a straight horizontal thread from the tip to tip + (length_px, 0) in both
rectified views, with the right view shifted left by the disparity.
"""
from __future__ import annotations

from typing import Any

import numpy as np
from pydantic import Field
from suturekit.framework.hookspecs import hookimpl
from suturekit.framework.plugin import (
    Detector,
    DetectorParams,
    Filter,
    Matcher,
    Params,
    Solver,
    Tracer,
)


class FixedTipParams(DetectorParams):
    left: tuple[float, float] = Field((100.0, 120.0), description="left tip, rectified px")
    right: tuple[float, float] = Field((80.0, 120.0), description="right tip, rectified px")


class FixedTip(Detector):
    """A tip at a fixed rectified position."""

    name = "fixed-tip"
    Params = FixedTipParams

    def detect(self, image: np.ndarray, ctx: Any) -> np.ndarray:
        x, y = getattr(self.params, ctx.view)
        return np.array([[x, y, 0.9], [x + 5.0, y + 40.0, 0.5]])


class InvertFilter(Filter):
    """Response = 1 - grey (dark things respond)."""

    name = "invert"

    def enhance(self, gray: np.ndarray, polarity: str) -> tuple[np.ndarray, np.ndarray]:
        response = (1.0 - gray) if polarity == "dark" else gray
        return response.astype(np.float32), np.full(gray.shape, self.params.sigmas[0], np.float32)


class DistanceSolver(Solver):
    """Euclidean distance from the source (the arrival time at unit speed)."""

    name = "distance"

    def run(self, inputs: dict[str, Any], ctx: Any) -> dict[str, Any]:
        h, w = inputs["potential"].shape
        x, y = inputs["source"]
        yy, xx = np.mgrid[0:h, 0:w]
        return {"time": np.hypot(xx - x, yy - y)}


class StraightParams(Params):
    length_px: float = Field(60.0, gt=1, description="how far the thread runs to the right of the tip")


class StraightTracer(Tracer):
    """A horizontal centreline of known length from the tip."""

    name = "straight"
    Params = StraightParams

    def run(self, inputs: dict[str, Any], ctx: Any) -> dict[str, Any]:
        tip = np.asarray(inputs["tip"], np.float64)
        t = np.linspace(0.0, self.params.length_px, 31)
        line = np.stack([tip[0] + t, np.full_like(t, tip[1])], axis=1)
        ctx.log("debug_line", line)
        return {"centerline": line, "end": line[-1].copy(), "turning_point": line[-5].copy(), "contour": line.round()}

    def reconcile(self, outputs: dict[str, Any], ctx: Any) -> dict[str, Any]:
        # a step over both views logs a value for one of them
        ctx.log("paired_end", outputs["left"]["end"], view="right")
        return outputs


class SameIndex(Matcher):
    """Pairs sample i of the left centreline with sample i of the right one."""

    name = "same-index"

    def run(self, inputs: dict[str, Any], ctx: Any) -> dict[str, Any]:
        left, right = inputs["centerline"]["left"], inputs["centerline"]["right"]
        n = min(len(left), len(right))
        return {"left": left[:n].copy(), "right": right[:n].copy()}


PLUGINS = (FixedTip, InvertFilter, DistanceSolver, StraightTracer, SameIndex)


@hookimpl
def suturekit_register_plugins(register: Any) -> None:
    for cls in PLUGINS:
        register(cls)


PIPELINE_TOML = """
name = "fake"
description = "framework test pipeline"

[stages.detect]
plugin = "fixed-tip"

[stages.enhance]
plugin = "invert"
params = { sigmas = [2.0] }

[stages.arrival]
plugin = "distance"

[stages.trace]
plugin = "straight"

[stages.match]
plugin = "same-index"
"""
