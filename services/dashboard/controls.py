"""Messages the dashboard's controls send (pure builders; the node publishes them).

* Goal/1 on ``goal``: a click on the floor or typed x/y.
* SettingsUpdate/1 on ``settings/cbf``: ``mode`` (semantic|geometric), ``lambda_c``,
  ``lambda_s``, ``bias``; on ``settings/controller``: ``controller`` (cbf|state),
  ``gamma_bar``. The receiving service validates and applies all values or none.
* SimControl/1 on ``sim/control``: pause, resume, trigger a scenario event now.
* Reset/1 on ``reset``: load another scenario into the running stack ("Load scenario").
"""

from __future__ import annotations

import math
import uuid
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

from schemas.classes import ClassTable, ClassTableError, load_class_table
from schemas.messages import Goal, Reset, SettingsUpdate, SettingValue, SimControl
from services.dashboard.errors import DashboardError
from services.dashboard.geometry import ray_floor
from services.foundation.errors import ScenarioError
from services.foundation.scenario import load_scenario, scenario_path


@dataclass(frozen=True)
class Range:
    """Allowed range of a numeric live setting (the slider's bounds)."""

    lo: float
    hi: float
    step: float
    default: float


CBF_RANGES: dict[str, Range] = {
    "lambda_c": Range(0.1, 10.0, 0.1, 3.0),
    "lambda_s": Range(0.1, 10.0, 0.1, 2.0),
    "bias": Range(0.0, 3.0, 0.05, 0.75),
}
"""Sliders of ``settings/cbf`` (paper values as defaults; docs/math.md section 2)."""

CONTROLLER_RANGES: dict[str, Range] = {"gamma_bar": Range(0.01, 1.0, 0.01, 0.1)}
"""Sliders of ``settings/controller`` (gamma_bar in (0, 1])."""

CHOICES: dict[tuple[str, str], tuple[str, ...]] = {
    ("cbf", "mode"): ("semantic", "geometric"),
    ("controller", "controller"): ("cbf", "state"),
}
"""Dropdown settings: (service, key) -> allowed values."""


def goal_message(x: float, y: float, tolerance: float, theta: float | None = None) -> Goal:
    """A Goal/1 at world ``(x, y)``, m; raises for non-finite input."""
    for name, v in (("x", x), ("y", y), ("tolerance", tolerance)):
        if not math.isfinite(v):
            raise DashboardError(f"{name}: {v} is not finite")
    if theta is not None and not math.isfinite(theta):
        raise DashboardError(f"theta: {theta} is not finite")
    return Goal(x=float(x), y=float(y), theta=theta, tolerance=float(tolerance))


def goal_from_click(
    ray_origin: Sequence[float], ray_direction: Sequence[float], tolerance: float
) -> Goal | None:
    """The goal where a click's ray meets the floor (z = 0), or None if it misses."""
    hit = ray_floor(ray_origin, ray_direction, 0.0)
    if hit is None:
        return None
    return goal_message(hit[0], hit[1], tolerance)


def settings_update(service: str, values: Mapping[str, SettingValue]) -> SettingsUpdate:
    """A SettingsUpdate/1 for ``service``, checked against what the controls offer.

    Numeric values must lie in the slider range and choices among the allowed ones (so
    the dashboard never sends what it could not have shown).
    """
    if not values:
        raise DashboardError("values: empty settings update")
    ranges = {"cbf": CBF_RANGES, "controller": CONTROLLER_RANGES}.get(service)
    if ranges is None:
        raise DashboardError(f"service: {service!r} has no live settings on the dashboard")
    clean: dict[str, SettingValue] = {}
    for key, value in values.items():
        choices = CHOICES.get((service, key))
        if choices is not None:
            if value not in choices:
                raise DashboardError(f"{service}.{key}: {value!r} not one of {choices}")
            clean[key] = value
            continue
        r = ranges.get(key)
        if r is None:
            raise DashboardError(f"{service}.{key}: not a live setting")
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise DashboardError(f"{service}.{key}: {value!r} is not a number")
        v = float(value)
        if not (r.lo <= v <= r.hi):
            raise DashboardError(f"{service}.{key}: {v} outside [{r.lo}, {r.hi}]")
        clean[key] = v
    return SettingsUpdate(service=service, values=clean)


def sim_control(action: str, event: int | None = None) -> SimControl:
    """A SimControl/1: ``pause``, ``resume`` or ``trigger_event``.

    ``event`` is the event index, or None for the next scripted event not yet started.
    """
    if action not in ("pause", "resume", "trigger_event"):
        raise DashboardError(f"action: {action!r}, expected pause, resume or trigger_event")
    if event is not None and (action != "trigger_event" or event < 0):
        raise DashboardError(f"event: {event} only for trigger_event, and >= 0")
    if action == "pause":
        return SimControl(action="pause")
    if action == "resume":
        return SimControl(action="resume")
    return SimControl(action="trigger_event", event=event)


def class_table(path: str | None) -> ClassTable | None:
    """The class table of file ``path`` (the ``classes`` setting); None for None.

    Raises :class:`DashboardError` naming the file when it does not load.
    """
    if path is None:
        return None
    try:
        return load_class_table(path)
    except ClassTableError as exc:
        raise DashboardError(f"classes: {exc}") from None


def scenario_goal(name_or_path: str, classes: str | None = None) -> Goal:
    """The goal of a scenario (shipped name or path), as the stack's start sends it.

    ``classes``: the class table file the scenario is checked against (the dashboard's
    ``classes`` setting, the simulator's), None = the scenario's own or the shipped one.
    Raises :class:`DashboardError` naming the file and the offending field when the
    scenario does not load.
    """
    table = class_table(classes)
    try:
        sc = load_scenario(name_or_path, table)
    except ScenarioError as exc:
        raise DashboardError(f"scenario: {exc}") from None
    x, y = sc.goal.position[0], sc.goal.position[1]
    return goal_message(x, y, sc.goal.tolerance, sc.goal.heading)


def load_scenario_reset(
    name_or_path: str, seed: int, run_id: str | None = None, classes: str | None = None
) -> Reset:
    """A Reset/1 that loads a scenario into the running stack, checked here first.

    The simulator restarts with ``scenario`` (the file's absolute path, so a simulator
    started in another folder finds it) and ``seed``; every other service restarts with
    its start settings; the dashboard restarts with ``scenario`` set and then publishes
    the scenario's goal (latched), as the stack's start does. A scenario that does not
    load, or a negative seed, is refused before anything is sent, so a typo never resets
    the stack. ``run_id``: None makes a fresh one (``dashboard-<12 hex>``). ``classes``:
    the class table file to check against (:func:`scenario_goal`).
    """
    text = name_or_path.strip()
    if not text:
        raise DashboardError("scenario: empty (a shipped name or a path to a .toml file)")
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise DashboardError(f"seed: {seed!r} must be an integer >= 0")
    scenario_goal(text, classes)
    path = str(scenario_path(text).resolve())
    return Reset(
        run_id=run_id or f"dashboard-{uuid.uuid4().hex[:12]}",
        settings={"simulator": {"scenario": path, "seed": seed}, "dashboard": {"scenario": path}},
    )
