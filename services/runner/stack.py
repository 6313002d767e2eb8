"""The stack of one run, built from its settings (pure), and written as TOML."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from services.runner.config import RunSettings
from services.simulator.scenario import Scenario, scenario_path
from services.supervisor.stack import Stack, parse_stack

PIPELINE = ("simulator", "perception", "mapper", "cbf", "planner", "controller")
"""Services of the closed loop, in data-flow order (each depends on the one before)."""
FAULT_SNAPSHOT_EVERY = 5
"""Mapper snapshot period in runs with faults, frames (the default is 50)."""


def toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int | float):
        return repr(v)
    if isinstance(v, str | Path):
        return '"' + str(v).replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, list | tuple):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{ " + ", ".join(f'"{k}" = {toml_value(x)}' for k, x in v.items()) + " }"
    raise TypeError(f"cannot write {type(v).__name__} as TOML")


def service_settings(
    settings: RunSettings, scenario: Scenario, out: Path
) -> dict[str, dict[str, Any]]:
    """Per-service ``--set`` values implied by the run settings."""
    sets: dict[str, dict[str, Any]] = {
        "simulator": {
            "scenario": str(scenario_path(settings.scenario).resolve()),
            "clock": settings.clock,
            "seed": settings.seed,
            "max_time": settings.max_time,
            "start_paused": True,
        },
        "perception": {},
        "mapper": {"snapshot_path": str((out / "mapper_snapshot.msgpack").resolve())},
        "cbf": {"mode": settings.map},
        "planner": {},
        "controller": {"controller": settings.controller, "gamma_bar": settings.gamma,
                       "clock": settings.clock, "follow_path": settings.planner == "on"},
        "dashboard": {},
    }
    if settings.faults:  # a killed mapper comes back with a library at most 1 s old
        sets["mapper"]["snapshot_every"] = FAULT_SNAPSHOT_EVERY
    for svc, values in settings.set.items():
        sets.setdefault(svc, {}).update(values)
    return sets


def stack_toml(settings: RunSettings, scenario: Scenario, out: Path, router_port: int,
               api_port: int, available: set[str]) -> str:
    """The run's stack file: the closed loop in dependency order on free ports."""
    sets = service_settings(settings, scenario, out)
    names = [s for s in PIPELINE if s in available
             and not (s == "planner" and settings.planner == "off")]
    if settings.dashboard and "dashboard" in available:
        names.append("dashboard")
    lines = [
        f'name = "run-{scenario.name}"',
        "[router]",
        f'listen = ["tcp/127.0.0.1:{router_port}"]',
        "[api]",
        f"port = {api_port}",
        "[defaults]",
        'restart = "on-failure"',
        "backoff_initial = 0.2",
        "backoff_max = 2.0",
        "ready_timeout = 60.0",
    ]
    prev: str | None = None
    for name in names:
        lines += ["[[services]]", f'name = "{name}"']
        if name != "dashboard":
            if prev is not None:
                lines.append(f'depends_on = ["{prev}"]')
            prev = name
        if sets.get(name):
            lines.append(f"set = {toml_value(sets[name])}")
    return "\n".join(lines) + "\n"


def build_stack(text: str, base_dir: Path) -> Stack:
    return parse_stack(text, "run stack", base_dir)
