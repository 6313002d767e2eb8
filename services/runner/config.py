"""Typed settings of one closed-loop run (what ``semnav run`` takes)."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any, Literal

from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    ValidationError,
    field_validator,
    model_validator,
)

from services.cbf.config import CbfSettings
from services.controller.config import ControllerSettings
from services.dashboard.config import DashboardSettings
from services.foundation.constraints import GammaBar
from services.foundation.registry import ServiceName
from services.mapper.config import MapperSettings
from services.perception.config import PerceptionSettings
from services.planner.config import PlannerSettings
from services.runner.progress import ProgressSettings
from services.runtime import ServiceSets, SettingsError, apply_override
from services.simulator.config import SimulatorSettings

EPISODE_MODELS: dict[str, type[BaseModel]] = {
    "simulator": SimulatorSettings,
    "perception": PerceptionSettings,
    "mapper": MapperSettings,
    "cbf": CbfSettings,
    "planner": PlannerSettings,
    "controller": ControllerSettings,
}
"""The settings model of each service of an episode's stack: what the noise presets and an
evaluation's ``set`` are checked against before any episode runs."""

RUN_MODELS: dict[str, type[BaseModel]] = {**EPISODE_MODELS, "dashboard": DashboardSettings}
"""The settings model of each service a run's stack may hold (``semnav run --dashboard``)."""


RUN_KEYS: dict[str, tuple[str, str]] = {
    "gamma": ("controller", "gamma_bar"),
    "controller": ("controller", "controller"),
    "map": ("cbf", "mode"),
    "clock": ("simulator", "clock"),
    "seed": ("simulator", "seed"),
    "max_time": ("simulator", "max_time"),
}
"""RunSettings field -> the service setting it sets (a scenario may default it, and a
``set`` of that setting is the field's value: :func:`services.runner.stack.resolve_settings`)."""

RUN_OWNED: dict[tuple[str, str], str] = {
    ("simulator", "scenario"): "the run's scenario (semnav run SCENARIO)",
    ("simulator", "start_paused"): "the run, which starts the clock once the stack is up",
    ("mapper", "snapshot_path"): "the run, which keeps the map in its --out",
    ("mapper", "scenario"): "the run, from its scenario",
    ("mapper", "resume_from"): "--resume-map",
    ("controller", "clock"): "--clock, which sets the simulator's and the controller's",
    ("controller", "follow_path"): "--planner",
}
"""Service settings that a run's own machinery sets, with what sets them: a ``set`` of one
is refused, since the run would then judge or record another run than its stack ran."""


def refuse_owned(
    sets: Mapping[str, Mapping[str, Any]], owners: Mapping[tuple[str, str], str]
) -> None:
    """Raise ValueError naming every ``svc.key`` of ``sets`` that ``owners`` sets instead."""
    refused = [
        f"{svc}.{key} is set by {owners[(svc, key)]}"
        for svc, values in sets.items()
        for key in values
        if (svc, key) in owners
    ]
    if refused:
        raise ValueError("; ".join(refused))


class SetsError(ValueError):
    """Per-service settings that their services would refuse.

    Attributes:
        problems: ``(service, dotted field, reason)`` of each refused setting; the field is
            ``""`` for a service that is not one of the stack's or a whole-model check.
    """

    def __init__(self, problems: list[tuple[str, str, str]]) -> None:
        self.problems = problems
        super().__init__("; ".join(f"{s}.{f}: {r}" if f else f"{s}: {r}" for s, f, r in problems))


def check_sets(
    sets: ServiceSets, models: Mapping[str, type[BaseModel]] = EPISODE_MODELS
) -> ServiceSets:
    """``sets`` if every service is one of ``models`` and its model takes its values.

    Each service's dotted keys are applied and validated as the service applies them at
    start (``services.runtime.build_settings``: the model's defaults, then the values).

    Raises:
        SetsError: every unknown service, and every key or value a model refuses, named
            ``service.field``.
    """
    problems: list[tuple[str, str, str]] = []
    for svc, values in sets.items():
        model = models.get(svc)
        if model is None:
            problems.append((svc, "", f"not a service of the stack ({', '.join(models)})"))
            continue
        data: dict[str, Any] = {}
        try:
            for key, value in values.items():
                apply_override(data, key, value)
            model.model_validate(data)
        except SettingsError as exc:
            problems.append((svc, "", str(exc)))
        except ValidationError as exc:
            problems += [
                (svc, ".".join(str(p) for p in e["loc"]), e["msg"].removeprefix("Value error, "))
                for e in exc.errors(include_url=False)
            ]
    if problems:
        raise SetsError(problems)
    return sets


class FaultSpec(BaseModel):
    """One fault injected into a run through the supervisor's HTTP API.

    ``kill``: SIGKILL (the supervisor's restart policy brings the service back);
    ``freeze``: SIGSTOP for ``seconds`` s of wall time, then SIGCONT; ``delay``: the
    service delays every message it publishes by ``ms`` ms for ``seconds`` s of wall time.
    """

    model_config = ConfigDict(extra="forbid", use_attribute_docstrings=True)

    at: float = Field(ge=0.0, le=3600.0)
    """inject once the recorded sim time reaches this, s"""
    service: ServiceName
    action: Literal["kill", "freeze", "delay"]
    seconds: float | None = Field(None, gt=0.0, le=600.0)
    """freeze/delay: length, s of wall time"""
    ms: int | None = Field(None, ge=1, le=60_000)
    """delay: per message, ms"""

    @model_validator(mode="after")
    def _fields_of_action(self) -> FaultSpec:
        if self.action == "kill" and (self.seconds is not None or self.ms is not None):
            raise ValueError("kill takes neither seconds nor ms")
        if self.action == "freeze" and (self.seconds is None or self.ms is not None):
            raise ValueError("freeze needs seconds and takes no ms")
        if self.action == "delay" and (self.seconds is None or self.ms is None):
            raise ValueError("delay needs ms and seconds")
        return self

    @property
    def label(self) -> str:
        """Short description, e.g. ``delay cbf 500 ms for 3 s at 4 s``."""
        what = ""
        if self.action == "freeze":
            what = f" for {self.seconds:g} s"
        elif self.action == "delay":
            what = f" {self.ms} ms for {self.seconds:g} s"
        return f"{self.action} {self.service}{what} at {self.at:g} s"


MapMode = Literal["semantic", "geometric"]
"""``--map``: the CBF of the object-aware (semantic) or the geometric map."""
ControllerKind = Literal["cbf", "state"]
"""``--controller``: the MPC-CBF or the classic MPC with state constraints."""
PlannerMode = Literal["on", "off"]
"""``--planner``: with the global planner, or the local MPC-CBF toward the goal only."""
RunSets = dict[str, dict[str, str | int | float | bool | list[Any]]]
"""Per-service settings of a run: {service: {dotted key: value}} (``--set``)."""


class RunSettings(BaseModel):
    """One run: a scenario under a map mode, a controller and a clock.

    A field left at its default takes the scenario's ``[settings]`` value where it has one
    (``services.runner.stack.RUN_KEYS``: ``gamma`` from ``controller.gamma_bar`` ...); a
    field given explicitly (``semnav run --gamma``) wins over the scenario.
    """

    model_config = ConfigDict(extra="forbid", use_attribute_docstrings=True)

    scenario: str
    """shipped scenario name or path of a scenario file"""
    map: MapMode = "semantic"
    """CBF mode"""
    controller: ControllerKind = "cbf"
    """MPC-CBF or classic MPC"""
    planner: PlannerMode = "on"
    """global planner: on (the controller follows its path) or off (local MPC-CBF toward the goal
    only, the paper's setting)"""
    gamma: GammaBar = 0.1
    """gamma_bar of the DCBF constraint"""
    clock: Literal["lockstep", "realtime"] = "lockstep"
    seed: int = Field(0, ge=0)
    max_time: float = Field(60.0, gt=0.0)
    """simulated time limit, s"""
    out: Path = Field(Path("runs/latest"))
    """output directory"""
    resume_map: Path | None = None
    """start the mapper from this snapshot of an earlier run of the same scenario (default: an empty
    map)"""
    dashboard: bool = False
    """also start the dashboard"""
    record: bool = False
    """also record the wire into run.mcap"""
    figures: Literal["all", "top_down", "failures"] = "all"
    """figures written at the end: all (top_down.png, regions.png, consistency.png), only
    top_down.png, or top_down.png only when the goal was not reached (an evaluation: drawing
    is most of an episode's bookkeeping)"""
    stop_on_collision: bool = True
    """end the run at the first collision"""
    wall_timeout: float = Field(900.0, gt=0.0)
    """give up after this much wall time, s (a stuck stack)"""
    ready_timeout: float = Field(120.0, gt=0.0)
    """stack start-up limit, s"""
    classes: Path | None = None
    """class table file (schemas/classes.py) for simulator and perception; None = the scenario's
    settings.classes, else the shipped table"""
    set: RunSets = Field(default_factory=dict)
    """extra per-service settings: {service: {key: value}}, above the scenario's and the run's
    fields; ``semnav run`` checks them, with the scenario's, before the stack starts
    (``services.runner.checks.check_service_settings``). One of :data:`RUN_KEYS` becomes its
    field's value; one of :data:`RUN_OWNED` is refused."""
    faults: list[FaultSpec] = Field(default_factory=list)
    """faults to inject, by sim time (see FaultSpec)"""
    progress: ProgressSettings = Field(default_factory=ProgressSettings)
    """when a run that makes no progress ends 'stuck' (services.runner.progress)"""

    @field_validator("set")
    @classmethod
    def _not_the_runs_own(cls, v: RunSets) -> RunSets:
        refuse_owned(v, RUN_OWNED)
        return v
