"""Hassouna and Farag's multistencil fast marching (Section IV-B, eq. 15-21) as a solver plugin."""

from __future__ import annotations

from typing import Any, Literal

from pydantic import Field
from suturekit.framework.hookspecs import hookimpl

from ._marching import MarchingParams, MarchingSolver
from .fast_marching import DEFAULT_COMBINE, DEFAULT_SOURCE_RADIUS, MAX_SOURCE_RADIUS


class MFMMParams(MarchingParams):
    order: Literal[1, 2] = Field(
        2,
        description="2: eq. 19 where both upwind neighbours on a side are frozen and monotone, "
        "else first order; 1: first order",
    )
    combine: Literal["aligned", "min", "quadratic"] = Field(
        DEFAULT_COMBINE,
        description="how the cross and the 45° stencils combine: aligned (the stencil closer to "
        "the front's normal; the most accurate), min (the paper's) or quadratic (Kroon's msfm2d)",
    )
    source_radius: int = Field(
        DEFAULT_SOURCE_RADIUS["mfmm"],
        ge=0,
        le=MAX_SOURCE_RADIUS,
        description="seed the (2r+1)² pixels around the tip with straight-segment times "
        "(0: the tip alone)",
    )


class MFMM(MarchingSolver):
    """Multistencil fast marching over the 8 neighbours (eq. 15-21)."""

    name = "mfmm"
    scheme = "mfmm"
    Params = MFMMParams

    def marching_options(self) -> dict[str, Any]:
        p: MFMMParams = self.params  # type: ignore[assignment]
        return {"order": p.order, "combine": p.combine, "source_radius": p.source_radius}


@hookimpl
def suturekit_register_plugins(register) -> None:
    register(MFMM)
