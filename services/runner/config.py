"""Typed settings of one closed-loop run (what ``semnav run`` takes)."""

from __future__ import annotations

from pathlib import Path
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field


class RunSettings(BaseModel):
    """One run: a scenario under a map mode, a controller and a clock."""

    model_config = ConfigDict(extra="forbid")

    scenario: str = Field(description="shipped scenario name or path of a scenario file")
    map: Literal["semantic", "geometric"] = Field("semantic", description="CBF mode")
    controller: Literal["cbf", "state"] = Field("cbf", description="MPC-CBF or classic MPC")
    gamma: float = Field(0.1, gt=0.0, le=1.0, description="gamma_bar of the DCBF constraint")
    clock: Literal["lockstep", "realtime"] = "lockstep"
    seed: int = Field(0, ge=0)
    max_time: float = Field(60.0, gt=0.0, description="simulated time limit, s")
    out: Path = Field(Path("runs/latest"), description="output directory")
    dashboard: bool = Field(False, description="also start the dashboard")
    stop_on_collision: bool = Field(True, description="end the run at the first collision")
    wall_timeout: float = Field(
        900.0, gt=0.0, description="give up after this much wall time, s (a stuck stack)"
    )
    ready_timeout: float = Field(120.0, gt=0.0, description="stack start-up limit, s")
    set: dict[str, dict[str, str | int | float | bool]] = Field(
        default_factory=dict, description="extra per-service settings: {service: {key: value}}"
    )
