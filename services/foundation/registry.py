"""The registry of semnav's services: their names and the frame chain's order.

Every list of services elsewhere (the CLI's choices, the runner's stages, the
dashboard's health panel, the scenario's settings tables) derives from these tuples.
"""

from __future__ import annotations

from typing import Literal, get_args

PIPELINE: tuple[str, ...] = ("simulator", "perception", "mapper", "cbf", "planner", "controller")
"""The frame chain in data-flow order: a frame n travels simulator -> ... -> controller."""

REPLAYED: tuple[str, ...] = PIPELINE[1:]
"""What a replay of recorded frames feeds: the chain after the simulator."""

ServiceName = Literal[
    "simulator", "perception", "mapper", "cbf", "planner", "controller", "dashboard"
]
"""A service a stack file may list (the pipeline and the dashboard)."""

SERVICES: tuple[str, ...] = get_args(ServiceName)
"""Every service a stack may run, pipeline first."""

CONFIGURABLE: tuple[str, ...] = (*SERVICES, "supervisor")
"""Every process that takes settings (``--set SERVICE.KEY=VALUE``)."""

if SERVICES[: len(PIPELINE)] != PIPELINE:  # pragma: no cover - a typo in this file
    raise ImportError("registry: ServiceName must list PIPELINE first, in order")
