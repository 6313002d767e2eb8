"""``semnav up``: a stack file and a scenario, turned into the supervisor's command line.

The scenario (``--scenario``, else a ``simulator.scenario`` override, else the stack
file's) gives the stack's services its ``[settings]`` defaults, class table and object
colours (:func:`scenario_sets`), the supervisor the goal to send at start
(:func:`scenario_goal_argv`) and the mapper the identity its snapshots carry, with
``--resume-map`` checked against it before anything starts (:func:`mapper_sets`).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from schemas.classes import ClassTableError, load_class_table
from schemas.snapshot import SnapshotHeaderError, check_resume, read_header
from services.foundation.errors import ScenarioError
from services.foundation.scenario import load_scenario, scenario_path
from services.foundation.stack import StackError, load_stack
from services.mapper.config import MapperSettings
from services.runner.config import RUN_MODELS, SetsError, check_sets
from services.runner.stack import map_identity
from services.runtime import toml_value
from services.simulator.config import SimulatorSettings
from services.supervisor.__main__ import apply_overrides
from services.supervisor.__main__ import main as supervisor_main


def scenario_goal_argv(stack: str, scenario: str | None, sets: list[str]) -> list[str]:
    """``--goal X,Y[,THETA] --goal-tolerance T``: the goal of the stack's scenario.

    ``--goal X,Y[,THETA] --goal-tolerance T`` for the supervisor: the goal of the scenario
    the stack's simulator will run (``--scenario``, else a ``simulator.scenario`` override,
    else the stack file's, else the simulator's default). Empty when the stack has no
    simulator; SystemExit naming the file when the scenario cannot be loaded.
    """
    try:
        spec = load_stack(stack)
    except StackError as exc:
        raise SystemExit(f"semnav: {exc}") from None
    sim = next((s for s in spec.services if s.name == "simulator"), None)
    if sim is None:
        return []
    name = scenario
    for item in sets:
        key, _, value = item.partition("=")
        if key == "simulator.scenario" and name is None:
            name = value
    name = name or str(sim.set.get("scenario", SimulatorSettings().scenario))
    try:
        goal = load_scenario(name).goal
    except ScenarioError as exc:
        raise SystemExit(f"semnav: {exc}") from None
    xy = f"{goal.position[0]!r},{goal.position[1]!r}"
    if goal.heading is not None:
        xy += f",{goal.heading!r}"
    return ["--goal", xy, "--goal-tolerance", repr(goal.tolerance)]


def up(args: argparse.Namespace) -> int:
    """Start the stack of ``args`` under the supervisor, in the foreground; its exit code."""
    argv = ["--stack", args.stack]
    if not args.no_goal:
        argv += scenario_goal_argv(args.stack, args.scenario, list(args.set))
    for ep in args.router or []:
        argv += ["--router", ep]
    if args.api_port is not None:
        argv += ["--api-port", str(args.api_port)]
    scenario = args.scenario
    for item in args.set:  # `--set simulator.scenario=X` names the scenario as well
        if item.startswith("simulator.scenario="):
            scenario = item.partition("=")[2]
    try:
        sets = scenario_sets(args.stack, scenario, args.classes)
    except (ScenarioError, ClassTableError, StackError) as exc:
        print(f"semnav: {exc}", file=sys.stderr)
        return 2
    sets += args.set  # the command line's own, last: above the scenario's
    sets += mapper_sets(args.stack, sets, args.resume_map)
    refused = refused_settings(args.stack, sets)
    if refused:
        print(f"semnav up: {refused}", file=sys.stderr)
        return 2
    for s in sets:
        argv += ["--set", s]
    return supervisor_main(argv)


def refused_settings(stack_name: str, sets: list[str]) -> str | None:
    """Why a service of the stack would refuse its settings at start, or None.

    The stack file's ``set`` tables with ``sets`` (``SERVICE.KEY=VALUE``) applied are what
    each service receives; every semnav service's is checked against its settings model
    (:func:`services.runner.config.check_sets`), so that a bad field is refused here, named
    ``service.field``, instead of a service that exits and is restarted forever. None
    too for a stack or item the command cannot read (the supervisor then reports why).
    """
    try:
        stack = load_stack(stack_name)
        apply_overrides(stack, sets)
    except (StackError, ValueError):
        return None
    received = {s.name: s.set for s in stack.services if s.name in RUN_MODELS}
    try:
        check_sets(received, RUN_MODELS)
    except SetsError as exc:
        return str(exc)
    return None


def scenario_sets(stack_name: str, scenario: str | None, classes: str | None) -> list[str]:
    """``SERVICE.KEY=VALUE`` items of the scenario for ``semnav up``.

    ``SERVICE.KEY=VALUE`` items for ``semnav up``: the scenario (``scenario``, else the
    one the stack file gives the simulator) and what it implies for the stack's services
    (its [settings] defaults, class table file, object colours;
    :meth:`Scenario.service_settings`), and the class table.
    """
    stack = load_stack(stack_name)
    names = {s.name for s in stack.services}
    table = None if classes is None else load_class_table(classes)
    if scenario is None and "simulator" in names:
        given = stack.service("simulator").set.get("scenario")
        if isinstance(given, str) and given:
            path = scenario_path(given)
            scenario = str(
                path
                if path.is_absolute() or not (stack.base_dir / path).is_file()
                else stack.base_dir / path
            )
    if scenario is None:
        if table is None:
            return []
        quoted = toml_value(str(Path(classes or "").resolve()))
        readers = ("simulator", "perception", "dashboard")
        return [f"{svc}.classes={quoted}" for svc in readers if svc in names]
    scen = load_scenario(scenario, table)
    out = [f"simulator.scenario={scenario_path(scenario).resolve()}"]
    for svc, values in scen.service_settings().items():
        if svc in names:
            out += [f"{svc}.{k}={toml_value(v)}" for k, v in values.items()]
    return out


def mapper_sets(stack_name: str, sets: list[str], resume: str | None) -> list[str]:
    """``--set`` items telling the stack's mapper its scenario (and ``--resume-map``).

    ``--set`` items telling the stack's mapper the scenario it maps (so that its
    snapshots carry it) and, with ``--resume-map``, the snapshot to start from, checked
    here to be of that scenario before anything starts. Nothing for a stack the command
    cannot read (the supervisor then reports why).
    """
    try:
        stack = load_stack(stack_name)
        apply_overrides(stack, sets)
        names = {s.name for s in stack.services}
        if "mapper" not in names:
            if resume is not None:
                raise SystemExit(f"semnav: --resume-map: stack {stack_name!r} has no mapper")
            return []
        sim = stack.service("simulator").set if "simulator" in names else {}
        scenario = load_scenario(str(sim.get("scenario", SimulatorSettings().scenario)))
    except (StackError, ValueError, ScenarioError):
        return []
    identity = map_identity(scenario)
    out = [f"mapper.scenario={json.dumps(identity)}"]
    if resume is not None:
        path = Path(
            resume
            or stack.service("mapper").set.get("snapshot_path", MapperSettings().snapshot_path)
        )
        try:
            check_resume(read_header(path), identity, path)
        except SnapshotHeaderError as exc:
            raise SystemExit(f"semnav: --resume-map: {exc}") from None
        out.append(f"mapper.resume_from={json.dumps(str(path))}")
    return out
