"""The stack of one run, built from its settings (pure), and written as TOML."""

from __future__ import annotations

import importlib.util
from pathlib import Path
from typing import Any

from pydantic import ValidationError

from schemas.snapshot import scenario_identity
from services.foundation.errors import ScenarioError
from services.foundation.registry import PIPELINE, SERVICES
from services.foundation.scenario import Scenario, scenario_path
from services.foundation.stack import Stack, parse_stack
from services.runner.config import RUN_KEYS, RunSettings
from services.runtime import SettingsError, toml_value

SNAPSHOT_NAME = "mapper_snapshot.msgpack"
"""The mapper's snapshot in a run's output directory."""


def available_services() -> set[str]:
    """Services whose package is installed (``python -m services.<name>`` works)."""
    return {n for n in SERVICES if importlib.util.find_spec(f"services.{n}.__main__") is not None}


def map_identity(scenario: Scenario) -> str:
    """The identity a map of ``scenario`` carries.

    Its name and a hash of its objects and scripted events (schemas.snapshot.scenario_identity).
    """
    world = {
        "objects": [o.model_dump(mode="json", by_alias=True) for o in scenario.objects],
        "events": [e.model_dump(mode="json", by_alias=True) for e in scenario.events],
    }
    return scenario_identity(scenario.name, world)


def resolve_settings(settings: RunSettings, scenario: Scenario) -> RunSettings:
    """``settings`` with each run field's value where another layer gives it.

    A run field (:data:`~services.runner.config.RUN_KEYS`) takes, highest first: a ``set``
    of its service setting (``--set controller.gamma_bar=0.3`` is ``gamma`` 0.3, so that
    run.json records what the controller ran), the option given explicitly (``--gamma``),
    the scenario's ``[settings]`` default (``narrow_gap``'s ``controller.gamma_bar``), the
    run's default.

    Raises:
        SettingsError: a ``set`` value the run field refuses, named ``--set svc.key``.
        ScenarioError: a scenario default the run refuses, naming the scenario's field.
    """
    update: dict[str, Any] = {}
    where: dict[str, str] = {}
    for field, (svc, key) in RUN_KEYS.items():
        given = settings.set.get(svc, {})
        values = scenario.settings.service(svc)
        if key in given:
            update[field] = given[key]
            where[field] = f"--set {svc}.{key}"
        elif field not in settings.model_fields_set and key in values:
            update[field] = values[key]
            where[field] = f"settings.{svc}.{key}"
    if not update:
        return settings
    data = {**settings.model_dump(include=settings.model_fields_set), **update}
    try:
        return RunSettings.model_validate(data)
    except ValidationError as exc:
        problems = [
            (where.get(str(e["loc"][0]), str(e["loc"][0])), str(e["msg"]))
            for e in exc.errors(include_url=False)
        ]
        if any(origin.startswith("--set ") for origin, _ in problems):
            raise SettingsError("; ".join(f"{o}: {m}" for o, m in problems)) from None
        file = str(scenario_path(settings.scenario))
        raise ScenarioError(file, [f"{o}: {m}" for o, m in problems]) from None


def service_settings(
    settings: RunSettings, scenario: Scenario, out: Path
) -> dict[str, dict[str, Any]]:
    """Per-service ``--set`` values of a run.

    The scenario's (its settings defaults, class table file, object colours), then those the run
    settings imply (after :func:`resolve_settings`: a run field not given takes the scenario's
    default), then ``settings.set``.
    """
    settings = resolve_settings(settings, scenario)
    sets: dict[str, dict[str, Any]] = {
        "simulator": {
            "scenario": str(scenario_path(settings.scenario).resolve()),
            "clock": settings.clock,
            "seed": settings.seed,
            "max_time": settings.max_time,
            "start_paused": True,
        },
        "perception": {},
        "mapper": {
            "snapshot_path": str((out / SNAPSHOT_NAME).resolve()),
            "scenario": map_identity(scenario),
        },
        "cbf": {"mode": settings.map},
        "planner": {},
        "controller": {
            "controller": settings.controller,
            "gamma_bar": settings.gamma,
            "clock": settings.clock,
            "follow_path": settings.planner == "on",
        },
        "dashboard": {},
    }
    if settings.resume_map is not None:
        sets["mapper"]["resume_from"] = str(settings.resume_map.resolve())
    merged = {svc: dict(values) for svc, values in scenario.service_settings().items()}
    for svc, values in sets.items():
        merged.setdefault(svc, {}).update(values)
    for svc, values in settings.set.items():
        merged.setdefault(svc, {}).update(values)
    return merged


def dashboard_port(settings: RunSettings, port: int) -> RunSettings:
    """``settings`` with its dashboard on ``port``, unless ``--set dashboard.port`` chose one.

    A run's dashboard listens on a free port like the run's router and API, so that it
    never collides with ``make run`` (8080) or another run; without ``dashboard`` the
    settings are returned as they are.
    """
    chosen = settings.set.get("dashboard", {})
    if not settings.dashboard or "port" in chosen:
        return settings
    sets = {**settings.set, "dashboard": {**chosen, "port": port}}
    return settings.model_copy(update={"set": sets})


def stack_services(settings: RunSettings, available: set[str]) -> tuple[str, ...]:
    """The services a run's stack runs, in dependency order (the dashboard last)."""
    names = [
        s for s in PIPELINE if s in available and not (s == "planner" and settings.planner == "off")
    ]
    if settings.dashboard and "dashboard" in available:
        names.append("dashboard")
    return tuple(names)


def stack_header(name: str, router_port: int, api_port: int, ready_timeout: float) -> list[str]:
    """The first lines of a runner's stack file: its name, loopback router and API ports.

    Every service restarts on failure (0.2 s, doubling to 2 s) and has ``ready_timeout``
    s to report ready.
    """
    return [
        f'name = "{name}"',
        "[router]",
        f'listen = ["tcp/127.0.0.1:{router_port}"]',
        "[api]",
        f"port = {api_port}",
        "[defaults]",
        'restart = "on-failure"',
        "backoff_initial = 0.2",
        "backoff_max = 2.0",
        f"ready_timeout = {ready_timeout}",
    ]


def stack_toml(
    settings: RunSettings,
    scenario: Scenario,
    out: Path,
    router_port: int,
    api_port: int,
    available: set[str],
) -> str:
    """The run's stack file: the closed loop in dependency order on free ports."""
    sets = service_settings(settings, scenario, out)
    names = stack_services(settings, available)
    lines = stack_header(f"run-{scenario.name}", router_port, api_port, 60.0)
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
    """The Stack of a run's stack file text (its relative paths below ``base_dir``)."""
    return parse_stack(text, "run stack", base_dir)
