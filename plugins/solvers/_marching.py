"""What the fast-marching solver plugins share: early stopping and the run adapter."""

from __future__ import annotations

import math
import threading
from typing import Any, ClassVar, Literal

import numpy as np
from pydantic import Field
from suturekit.framework.plugin import Params, Solver, StageContext

from .early_stop import source_component
from .fast_marching import check_speed_extremes, march_speed


class MarchingParams(Params):
    stop: Literal["mask-component", "none"] = Field(
        "mask-component",
        description="stop once the thread mask's component holding the source is frozen "
        "(mask-component; no early stop without a mask near the source), "
        "or march the whole image (none)",
    )
    mask_dilation_px: int = Field(
        3,
        ge=0,
        le=50,
        description="grow the mask by this radius before taking the source's component "
        "(a margin around the thread)",
    )
    snap_radius_px: float = Field(
        10.0,
        ge=0,
        le=500,
        description="when the source is off the mask, use the component nearest to it "
        "within this radius",
    )
    max_time: float | None = Field(
        None,
        gt=0,
        description="stop once arrival times exceed this (None: no limit); later pixels are inf",
    )


class MarchingSolver(Solver):
    """Arrival time M (eq. 11) by fast marching from the tip over speed = 1 / P̃."""

    scheme: ClassVar[str]

    def __init__(self, params: Params | None = None) -> None:
        super().__init__(params)
        self._buffers = threading.local()

    def _speed_buffer(self, shape: tuple[int, ...]) -> np.ndarray:
        """A float64 array of ``shape`` for the speed 1 / P̃, kept between runs (one per thread:
        the two views march at once), so a pair does not write a fresh whole-image array."""
        buffer = getattr(self._buffers, "speed", None)
        if buffer is None or buffer.shape != shape:
            buffer = self._buffers.speed = np.empty(shape, np.float64)
        return buffer

    def marching_options(self) -> dict[str, Any]:
        """The keyword arguments of `arrival_time` (`march_speed`) that the subclass's params select."""
        return {"order": self.params.order}  # type: ignore[attr-defined]

    def run(self, inputs: dict[str, Any], ctx: StageContext) -> dict[str, Any]:
        p: MarchingParams = self.params  # type: ignore[assignment]
        potential = np.asarray(inputs["potential"], dtype=np.float64)
        low = high = math.nan
        if potential.ndim == 2 and potential.size:
            low, high = potential.min(), potential.max()
        if not (low > 0 and high < np.inf):
            raise ValueError(
                "potential must be a non-empty 2-D array, finite and > 0 (speed = 1 / potential)"
            )
        speed = np.divide(1.0, potential, out=self._speed_buffer(potential.shape))
        # the speed's extremes are 1 / the potential's (a division rounds monotonically): the
        # solver need not scan the map again
        speed = check_speed_extremes(speed, 1.0 / high, 1.0 / low)
        source = np.asarray(inputs["source"], dtype=np.float64)
        stop_mask = None
        if p.stop == "mask-component":
            stop_mask = source_component(
                inputs.get("mask"),
                source,
                dilation_px=p.mask_dilation_px,
                snap_radius_px=p.snap_radius_px,
            )
            if stop_mask is not None:
                ctx.log("stop_mask", stop_mask)
        time = march_speed(
            speed,
            source,
            scheme=self.scheme,
            stop_mask=stop_mask,
            max_time=p.max_time,
            **self.marching_options(),
        )
        return {"time": time}
