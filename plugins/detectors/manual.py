"""The manual tip detector: the tip given by the user (params or ``--tip-left/--tip-right``), or
clicked in a window when a display and matplotlib's interactive backend are available."""
from __future__ import annotations

import os
from typing import Any

import numpy as np
from pydantic import Field
from suturekit.framework.errors import UsageError
from suturekit.framework.hookspecs import hookimpl
from suturekit.framework.plugin import Detector, DetectorParams, StageContext


class ManualParams(DetectorParams):
    left: tuple[float, float] | None = Field(None, description="the tip (x, y) in the ORIGINAL left image, pixels")
    right: tuple[float, float] | None = Field(None, description="the tip (x, y) in the ORIGINAL right image, pixels")
    click: bool = Field(True, description="when a point is missing and a display exists, ask for a click")


class Manual(Detector):
    """The tip where the user says it is (params, --tip-left/--tip-right, or a click)."""

    name = "manual"
    Params = ManualParams

    def detect(self, image: np.ndarray, ctx: StageContext) -> np.ndarray:
        view = ctx.view or "left"
        point = getattr(self.params, view)
        if point is None:
            point = self._click(image, view, ctx) if self.params.click and _has_display() else None
            if point is None:
                raise UsageError(
                    f"stage '{ctx.stage}' (manual): no {view} tip given: pass --tip-left X,Y --tip-right X,Y "
                    f"or set params {view} = [x, y] (no display to click on)"
                )
            return np.array([[point[0], point[1], 1.0]])  # clicked on the rectified image already
        xy = np.asarray(point, np.float64)[None]
        if ctx.rectification is not None:
            xy = ctx.rectification.to_rect(xy, view)
        h, w = ctx.image_shape or image.shape[:2]
        x, y = xy[0]
        if not (-0.5 <= x <= w - 0.5 and -0.5 <= y <= h - 0.5):
            raise UsageError(f"stage '{ctx.stage}' (manual): the {view} tip {tuple(point)} lies outside the {w}x{h} image")
        return np.array([[x, y, 1.0]])

    @staticmethod
    def _click(image: np.ndarray, view: str, ctx: StageContext) -> tuple[float, float] | None:
        try:
            import matplotlib.pyplot as plt
        except ImportError:
            return None
        fig = plt.figure(f"suturekit: click the thread's free end ({view})")
        rgb = image[..., ::-1] if image.ndim == 3 else image
        plt.imshow(rgb, cmap="gray" if image.ndim == 2 else None)
        plt.title(f"{view}: click the thread's free end (tip)")
        points = plt.ginput(1, timeout=0)
        plt.close(fig)
        return (float(points[0][0]), float(points[0][1])) if points else None


def _has_display() -> bool:
    if not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        return False
    try:
        import matplotlib

        return matplotlib.get_backend().lower() not in ("agg", "pdf", "svg", "ps", "cairo", "template")
    except ImportError:
        return False


@hookimpl
def suturekit_register_plugins(register: Any) -> None:
    register(Manual)
