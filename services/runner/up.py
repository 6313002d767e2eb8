"""``semnav up``: a stack file and a scenario, turned into the stack the supervisor runs.

:func:`plan_up` reads the stack file, the class table and the scenario once each and
derives everything from them:

- the scenario the simulator runs: ``--scenario``, else a ``--set simulator.scenario``,
  else the stack file's (relative to the stack file, as the simulator reads it), else the
  simulator's default; ``--scenario`` and a ``--set simulator.scenario`` naming different
  scenarios are refused;
- the ``SERVICE.KEY=VALUE`` items every service receives on top of the stack file's
  ``set`` tables, in this order: the scenario's (:func:`scenario_items`: its
  ``[settings]`` defaults, class table, object colours), the command line's, the
  mapper's (:func:`mapper_items`: the identity its snapshots carry, and ``--resume-map``
  checked against it before anything starts);
- the goal the supervisor sends at start: the scenario's;
- whether a service would refuse what it receives (:func:`refusal`), checked before
  anything starts.

A file that cannot be read, a bad item or a refused setting is an :class:`UpError` that
names the file, option or field; nothing has started then.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from pydantic import ValidationError

from schemas.classes import ClassTableError, load_class_table
from schemas.messages import Goal
from schemas.snapshot import SnapshotHeaderError, check_resume, read_header
from services.foundation.errors import ScenarioError
from services.foundation.scenario import Scenario, load_scenario, scenario_path
from services.foundation.stack import Stack, StackError, load_stack
from services.mapper.config import MapperSettings
from services.runner.config import RUN_MODELS, SetsError, check_sets
from services.runner.stack import map_identity
from services.runtime import parse_value, toml_value
from services.simulator.config import SimulatorSettings
from services.supervisor.__main__ import apply_overrides, serve

CLASS_READERS = ("simulator", "perception", "dashboard")
"""The services that take a class table (``classes``)."""


class UpError(Exception):
    """Why ``semnav up`` does not start; the message names the file, option or field."""


@dataclass(frozen=True)
class UpPlan:
    """What ``semnav up`` starts, read from its files once."""

    stack: Stack
    """The stack file with every item of :attr:`sets` applied: what each service gets."""
    sets: list[str]
    """``SERVICE.KEY=VALUE`` items applied, in order: scenario's, command line's, mapper's."""
    scenario: Scenario | None
    """The scenario the simulator runs (None: no simulator and no ``--scenario``)."""
    goal: Goal | None
    """The goal sent at start: the scenario's (None: no simulator, or not asked for)."""


def plan_up(
    stack_name: str,
    *,
    scenario: str | None = None,
    classes: str | None = None,
    sets: Sequence[str] = (),
    resume: str | None = None,
    send_goal: bool = True,
) -> UpPlan:
    """The stack ``semnav up`` runs for these options (module docstring); UpError if none."""
    try:
        stack = load_stack(stack_name)
    except StackError as exc:
        raise UpError(str(exc)) from None
    table = None
    if classes is not None:
        try:
            table = load_class_table(classes)
        except ClassTableError as exc:
            raise UpError(str(exc)) from None
    name = scenario_choice(stack, scenario, sets)
    scen = None
    if name is not None:
        try:
            scen = load_scenario(name, table)
        except ScenarioError as exc:
            raise UpError(str(exc)) from None
    applied = scenario_items(stack, name, scen, classes)
    applied += sets  # the command line's own, above the scenario's
    try:
        apply_overrides(stack, applied)
    except ValueError as exc:
        raise UpError(str(exc)) from None
    own = mapper_items(stack, scen, resume)
    apply_overrides(stack, own)
    reason = refusal(stack)
    if reason is not None:
        raise UpError(reason)
    goal = None
    if send_goal and scen is not None and stack.has("simulator"):
        goal = scenario_goal(scen)
    return UpPlan(stack, [*applied, *own], scen, goal)


def scenario_choice(stack: Stack, scenario: str | None, sets: Sequence[str]) -> str | None:
    """The scenario (name or path) the stack's simulator will run; None: none is named.

    ``scenario`` (``--scenario``), else the last ``simulator.scenario`` item of ``sets``,
    else the stack file's (a path relative to the stack file's folder when that file is
    there), else the simulator's default when the stack has one. UpError when
    ``--scenario`` and a ``--set simulator.scenario`` name different scenarios.
    """
    named = None
    for item in sets:
        key, _, value = item.partition("=")
        if key == "simulator.scenario":
            named = str(parse_value(value))
    if scenario is not None and named is not None and named != scenario:
        raise UpError(
            f"--scenario {scenario!r} and --set simulator.scenario={named!r} name "
            "different scenarios; give one"
        )
    if scenario is not None or named is not None:
        return scenario if scenario is not None else named
    if not stack.has("simulator"):
        return None
    given = stack.service("simulator").set.get("scenario")
    if isinstance(given, str) and given:
        path = scenario_path(given)
        beside = stack.base_dir / path
        return str(beside if not path.is_absolute() and beside.is_file() else path)
    return SimulatorSettings().scenario


def scenario_items(
    stack: Stack, name: str | None, scen: Scenario | None, classes: str | None
) -> list[str]:
    """``SERVICE.KEY=VALUE`` items of scenario ``scen`` (read from ``name``) for the stack.

    The simulator's scenario (absolute path), and what the scenario implies for the
    stack's services (its [settings] defaults, class table file, object colours;
    :meth:`Scenario.service_settings`). Without a scenario, the class table file
    ``classes`` for the services that read one.
    """
    names = {s.name for s in stack.services}
    if scen is None or name is None:
        if classes is None:
            return []
        quoted = toml_value(str(Path(classes).resolve()))
        return [f"{svc}.classes={quoted}" for svc in CLASS_READERS if svc in names]
    out = []
    if "simulator" in names:
        out.append(f"simulator.scenario={scenario_path(name).resolve()}")
    for svc, values in scen.service_settings().items():
        if svc in names:
            out += [f"{svc}.{k}={toml_value(v)}" for k, v in values.items()]
    return out


def mapper_items(stack: Stack, scen: Scenario | None, resume: str | None) -> list[str]:
    """``--set`` items telling the stack's mapper the scenario it maps (and ``--resume-map``).

    The identity of ``scen`` that the mapper's snapshots carry and, with ``resume`` (a
    file, or ``""`` for the mapper's own ``snapshot_path`` in ``stack``), the snapshot to
    start from, checked here to be a map of ``scen``: UpError naming both identities if
    it is not. Nothing for a stack without a mapper, or one that runs no scenario (no
    simulator and no ``--scenario``).
    """
    if not stack.has("mapper"):
        if resume is not None:
            raise UpError(f"--resume-map: stack {stack.name!r} has no mapper")
        return []
    if scen is None:
        if resume is not None:
            raise UpError(f"--resume-map: stack {stack.name!r} runs no scenario to check it by")
        return []
    identity = map_identity(scen)
    out = [f"mapper.scenario={json.dumps(identity)}"]
    if resume is not None:
        mapper = stack.service("mapper").set
        path = Path(resume or mapper.get("snapshot_path", MapperSettings().snapshot_path))
        try:
            check_resume(read_header(path), identity, path)
        except SnapshotHeaderError as exc:
            raise UpError(f"--resume-map: {exc}") from None
        out.append(f"mapper.resume_from={json.dumps(str(path))}")
    return out


def refusal(stack: Stack) -> str | None:
    """Why a service of ``stack`` would refuse its settings at start, or None.

    Every semnav service's ``set`` table is checked against its settings model
    (:func:`services.runner.config.check_sets`), so that a bad field is refused here,
    named ``service.field``, instead of a service that exits and is restarted forever.
    """
    received = {s.name: s.set for s in stack.services if s.name in RUN_MODELS}
    try:
        check_sets(received, RUN_MODELS)
    except SetsError as exc:
        return str(exc)
    return None


def scenario_goal(scen: Scenario) -> Goal:
    """The Goal/1 of ``scen`` (world frame, m, rad), as the supervisor sends it."""
    g = scen.goal
    try:
        return Goal(x=g.position[0], y=g.position[1], theta=g.heading, tolerance=g.tolerance)
    except ValidationError as exc:
        raise UpError(f"goal of scenario {scen.name!r}: {exc.errors()[0]['msg']}") from None


def up(args: argparse.Namespace) -> int:
    """Start the stack of ``args`` under the supervisor, in the foreground; its exit code."""
    try:
        plan = plan_up(
            args.stack,
            scenario=args.scenario,
            classes=args.classes,
            sets=list(args.set),
            resume=args.resume_map,
            send_goal=not args.no_goal,
        )
    except UpError as exc:
        print(f"semnav up: {exc}", file=sys.stderr)
        return 2
    if args.router:
        plan.stack.router.listen = list(args.router)
    if args.api_port is not None:
        plan.stack.api.port = args.api_port
    return serve(plan.stack, plan.goal)
