"""The paper's fast marching method (Section IV-A, eq. 13-14, Algorithm 1) as a solver plugin."""

from __future__ import annotations

from typing import Literal

from pydantic import Field
from suturekit.framework.hookspecs import hookimpl

from ._marching import MarchingParams, MarchingSolver


class FMMParams(MarchingParams):
    order: Literal[1, 2] = Field(
        1,
        description="1: first order (eq. 13-14); 2: eq. 19 where both upwind neighbours on a "
        "side are frozen and monotone",
    )


class FMM(MarchingSolver):
    """Fast marching over the 4 neighbours (eq. 13-14, Algorithm 1)."""

    name = "fmm"
    scheme = "fmm"
    Params = FMMParams


@hookimpl
def suturekit_register_plugins(register) -> None:
    register(FMM)
