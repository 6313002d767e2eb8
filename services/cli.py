"""The ``semnav`` command line.

semnav up [--stack FILE] [--scenario NAME] [--classes FILE] [--no-goal]
          [--resume-map [FILE]] [--set SERVICE.KEY=VALUE]...
semnav status
semnav kill|freeze|resume|restart SERVICE [--seconds N]
semnav delay SERVICE --ms N [--seconds S]   delay everything SERVICE publishes
semnav service NAME [ARGS...]        run one service in the foreground
semnav experiments [--out DIR] [--only 1,2,3,4] [--seed N] [--planner on|off]
semnav scenes --family F --count N --seed S --out DIR    generated scenario files
semnav run SCENARIO [--map semantic|geometric] [--controller cbf|state] [--gamma G]
           [--planner on|off]
           [--clock lockstep|realtime] [--seed N] [--max-time S] [--out DIR] [--dashboard]
           [--classes FILE] [--noise nominal|high] [--set SERVICE.KEY=VALUE]... [--record]
           [--resume-map FILE]
semnav record OUT.mcap [--connect EP | --api URL] [--keys PATTERN...] [--duration S]
           [--no-viewer]
semnav replay IN.mcap [--connect EP] [--keys PATTERN...] [--rate R | --lockstep]
           [--set SERVICE.KEY=VALUE]... [--record OUT.mcap] [--force]
semnav info IN.mcap [--json]
semnav evaluate [--families F,..] [--scenes-per-family N] [--seed S] [--controllers C,..]
           [--noise N,..] [--workers W] [--scheduler tcp://HOST:PORT] [--out DIR] [--resume]
"""

from __future__ import annotations

import argparse
import json
import runpy
import sys
from typing import Any

from services.foundation.registry import CONFIGURABLE

DEFAULT_API = "http://127.0.0.1:7450"

# exit codes of `semnav run` and `semnav experiments` (README, "Running an experiment");
# 1 is any error before or around a run (bad scenario, stack failed), 2 argparse's usage error
EXIT_OK = 0
EXIT_ERROR = 1
EXIT_COLLISION = 3
EXIT_TIMEOUT = 4
EXIT_STUCK = 5
EXIT_INVALID = 6
EXIT_FINDING_FAILED = 7


def run_exit_code(result: dict[str, Any]) -> int:
    """The exit code of one run from its run.json summary: a collision first (a run that
    hit something failed even if it got there), then the end reason.
    """
    if result.get("collisions", 0):
        return EXIT_COLLISION
    return {
        "goal_reached": EXIT_OK,
        "collision": EXIT_COLLISION,
        "timeout": EXIT_TIMEOUT,
        "stuck": EXIT_STUCK,
    }.get(str(result.get("end_reason")), EXIT_INVALID)


SERVICES = CONFIGURABLE


def _api(method: str, url: str) -> Any:
    import httpx

    try:
        r = httpx.request(method, url, timeout=10.0)
    except httpx.HTTPError as exc:
        raise SystemExit(
            f"semnav: cannot reach the supervisor at {url} ({exc}); is it up?"
        ) from None
    if r.status_code >= 400:
        raise SystemExit(f"semnav: {r.json().get('detail', r.text)}")
    return r.json()


def scenario_goal_argv(stack: str, scenario: str | None, sets: list[str]) -> list[str]:
    """``--goal X,Y[,THETA] --goal-tolerance T`` for the supervisor: the goal of the scenario
    the stack's simulator will run (``--scenario``, else a ``simulator.scenario`` override,
    else the stack file's, else the simulator's default). Empty when the stack has no
    simulator; SystemExit naming the file when the scenario cannot be loaded.
    """
    from services.foundation.errors import ScenarioError
    from services.foundation.scenario import load_scenario
    from services.foundation.stack import StackError, load_stack
    from services.simulator.config import SimulatorSettings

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


def cmd_up(args: argparse.Namespace) -> int:
    from schemas.classes import ClassTableError
    from services.foundation.errors import ScenarioError
    from services.foundation.stack import StackError
    from services.supervisor.__main__ import main as supervisor_main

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
    sets += _mapper_sets(args.stack, sets, args.resume_map)
    for s in sets:
        argv += ["--set", s]
    return supervisor_main(argv)


def scenario_sets(stack_name: str, scenario: str | None, classes: str | None) -> list[str]:
    """``SERVICE.KEY=VALUE`` items for ``semnav up``: the scenario (``scenario``, else the
    one the stack file gives the simulator) and what it implies for the stack's services
    (its [settings] defaults, class table file, object colours;
    :meth:`Scenario.service_settings`), and the class table.
    """
    from pathlib import Path

    from schemas.classes import load_class_table
    from services.foundation.scenario import load_scenario, scenario_path
    from services.foundation.stack import load_stack
    from services.runtime import toml_value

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
        return [f"{svc}.classes={quoted}" for svc in ("simulator", "perception") if svc in names]
    scen = load_scenario(scenario, table)
    out = [f"simulator.scenario={scenario_path(scenario).resolve()}"]
    for svc, values in scen.service_settings().items():
        if svc in names:
            out += [f"{svc}.{k}={toml_value(v)}" for k, v in values.items()]
    return out


def _mapper_sets(stack_name: str, sets: list[str], resume: str | None) -> list[str]:
    """``--set`` items telling the stack's mapper the scenario it maps (so that its
    snapshots carry it) and, with ``--resume-map``, the snapshot to start from, checked
    here to be of that scenario before anything starts. Nothing for a stack the command
    cannot read (the supervisor then reports why).
    """
    from pathlib import Path

    from schemas.snapshot import SnapshotHeaderError, check_resume, read_header
    from services.foundation.errors import ScenarioError
    from services.foundation.scenario import load_scenario
    from services.foundation.stack import StackError, load_stack
    from services.mapper.config import MapperSettings
    from services.runner.stack import map_identity
    from services.simulator.config import SimulatorSettings
    from services.supervisor.__main__ import apply_overrides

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


def cmd_status(args: argparse.Namespace) -> int:
    rows = _api("GET", f"{args.api}/services")
    if args.json:
        print(json.dumps(rows, indent=2))
        return 0
    print(
        f"{'service':12s} {'state':9s} {'alive':5s} {'pid':>7s} {'restarts':>8s} "
        f"{'rate Hz':>7s} {'rejected':>8s}  last error"
    )
    for r in rows:
        st = r.get("last_status") or {}
        counters = st.get("counters") or {}
        print(
            f"{r['name']:12s} {r['state']:9s} {'yes' if r['alive'] else 'no':5s} "
            f"{r['pid'] or '-':>7} {r['restarts']:>8d} {st.get('rate_hz', 0.0):>7.1f} "
            f"{counters.get('rejected', 0):>8d}  {st.get('last_error') or ''}"
        )
    return 0


def cmd_action(args: argparse.Namespace) -> int:
    url = f"{args.api}/services/{args.service}/{args.action}"
    query = []
    if args.action == "delay":
        query.append(f"ms={args.ms}")
    if args.action in ("freeze", "delay") and args.seconds:
        query.append(f"seconds={args.seconds}")
    if query:
        url += "?" + "&".join(query)
    row = _api("POST", url)
    print(f"{row['name']}: {row['state']} (pid {row['pid']}, restarts {row['restarts']})")
    return 0


def cmd_service(args: argparse.Namespace) -> int:
    sys.argv = [f"services.{args.name}", *args.args]
    runpy.run_module(f"services.{args.name}", run_name="__main__", alter_sys=True)
    return 0


def run_settings(args: argparse.Namespace) -> Any:
    """``semnav run``'s RunSettings: only what the command line gives is set (the rest
    defaults to the scenario's [settings], then RunSettings' defaults).
    """
    from pathlib import Path

    from services.runner.config import RunSettings
    from services.runner.evaluation.config import noise_sets
    from services.runtime import SettingsError, parse_value

    out = Path(args.out) if args.out else Path("runs") / Path(args.scenario).stem
    given = {
        k: v
        for k, v in (
            ("map", args.map),
            ("controller", args.controller),
            ("gamma", args.gamma),
            ("clock", args.clock),
            ("seed", args.seed),
            ("max_time", args.max_time),
            ("classes", args.classes),
            ("planner", args.planner),
        )
        if v is not None
    }
    try:  # a noise preset's settings, below the command line's own --set
        sets: dict[str, dict[str, Any]] = noise_sets(args.noise) if args.noise else {}
    except SettingsError as exc:
        raise SystemExit(f"semnav run: --noise: {exc}") from None
    for item in args.set:
        key, sep, value = item.partition("=")
        svc, dot, field = key.partition(".")
        if not sep or not dot or not field:
            raise SystemExit(f"semnav: --set {item!r}: expected SERVICE.KEY=VALUE")
        sets.setdefault(svc, {})[field] = parse_value(value)
    if args.record:
        given["record"] = True
    if args.resume_map is not None:
        given["resume_map"] = Path(args.resume_map)
    return RunSettings(scenario=args.scenario, out=out, dashboard=args.dashboard, set=sets, **given)


def cmd_run(args: argparse.Namespace) -> int:
    from pydantic import ValidationError

    from schemas.classes import ClassTableError
    from schemas.snapshot import SnapshotHeaderError
    from services.foundation.errors import ScenarioError
    from services.runner.run import Run

    try:
        settings = run_settings(args)
        result = Run(settings).execute()
    except (ScenarioError, ClassTableError, ValidationError) as exc:
        raise SystemExit(f"semnav: {exc}") from None
    except SnapshotHeaderError as exc:
        raise SystemExit(f"semnav: --resume-map: {exc}") from None
    out = settings.out
    if not result["valid"]:
        print(
            f"invalid run ({result['end_reason']}): {result['invalid_reason']}; results "
            f"so far in {out}/",
            file=sys.stderr,
        )
        return EXIT_INVALID
    dist = result.get("final_distance_to_goal")
    where = (
        ""
        if dist is None
        else (
            f", true position {dist:.3f} m from the goal (tolerance "
            f"{result.get('goal_tolerance')} m)"
        )
    )
    stuck = (
        ""
        if result.get("stuck_for") is None
        else (f", no progress for {result['stuck_for']:.1f} s")
    )
    print(
        f"{result['end_reason']}: reached_goal {result['reached_goal']}, time to goal "
        f"{result['time_to_goal']}{where}{stuck}, collisions {result['collisions']}, path "
        f"{result['path_length']:.2f} m; results in {out}/"
    )
    return run_exit_code(result)


def cmd_experiments(args: argparse.Namespace) -> int:
    from pathlib import Path

    from services.runner.config import RunSettings
    from services.runner.experiments import RunOutcome, run_all
    from services.runner.run import Run

    out = Path(args.out)

    def run(label: str, settings: RunSettings) -> RunOutcome:
        settings = settings.model_copy(update={"out": out / label})
        print(
            f"== {label}: {settings.scenario}, {settings.map} map, {settings.controller}, "
            f"gamma {settings.gamma}",
            file=sys.stderr,
        )
        r = Run(settings)
        summary = r.execute()
        assert r.record is not None
        return RunOutcome(label, settings, summary, r.record, r.grids)

    only = {int(x) for x in args.only.split(",")} if args.only else None
    base = RunSettings(
        scenario="corridor", seed=args.seed, max_time=args.max_time, out=out, planner=args.planner
    )
    report, found = run_all(run, out, base, only)
    failed = [x for x in found if not x.passed]
    for x in failed:
        print(f"finding failed: experiment {x.experiment}: {x.claim} ({x.detail})", file=sys.stderr)
    print(f"report: {report}; {len(found) - len(failed)} of {len(found)} findings hold")
    return EXIT_FINDING_FAILED if failed else EXIT_OK


def cmd_evaluate(args: argparse.Namespace) -> int:
    from pathlib import Path

    from pydantic import ValidationError

    from services.runner.evaluation.config import EvaluationSettings
    from services.runner.evaluation.evaluate import EvaluationError, evaluate
    from services.runtime import validation_reason

    given = {
        k: v
        for k, v in {
            "families": args.families,
            "scenes_per_family": args.scenes_per_family,
            "seed": args.seed,
            "controllers": args.controllers,
            "noise": args.noise,
            "gamma": args.gamma,
            "workers": args.workers,
            "scheduler": args.scheduler,
            "out": Path(args.out),
            "resume": args.resume,
            "batch_size": args.batch_size,
            "time_limit_factor": args.time_limit_factor,
            "dashboard": args.dask_dashboard,
        }.items()
        if v is not None
    }
    try:
        settings = EvaluationSettings(**given)
    except ValidationError as exc:
        reason = validation_reason(exc).replace("Value error, ", "")
        raise SystemExit(f"semnav evaluate: {reason}") from None
    try:
        summary = evaluate(settings)
    except EvaluationError as exc:
        raise SystemExit(f"semnav evaluate: {exc}") from None
    except KeyboardInterrupt:
        return 130
    print(f"{summary['episodes']} episodes; report {settings.out / 'report.md'}")
    return 0


def cmd_scenes(args: argparse.Namespace) -> int:
    from pathlib import Path

    from services.scenes.core import SceneGenerationError, write_scenes

    try:
        paths = write_scenes(args.family, args.count, args.seed, Path(args.out))
    except SceneGenerationError as exc:
        raise SystemExit(f"semnav scenes: {exc}") from None
    for p in paths:
        print(p)
    return 0


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="semnav", description="semantically safe navigation stack")
    sub = ap.add_subparsers(dest="command", required=True)

    up = sub.add_parser("up", help="start the stack under the supervisor (foreground)")
    up.add_argument("--stack", default="default", help="shipped stack name or TOML path")
    up.add_argument(
        "--scenario",
        default=None,
        help="scenario name or path for the simulator "
        "(its [settings] defaults go to the stack's services)",
    )
    up.add_argument(
        "--classes",
        default=None,
        metavar="FILE",
        help="class table file (TOML) adding classes to the shipped table",
    )
    up.add_argument("--set", action="append", default=[], metavar="SERVICE.KEY=VALUE")
    up.add_argument(
        "--resume-map",
        nargs="?",
        const="",
        default=None,
        metavar="FILE",
        help="start the mapper from this snapshot of an earlier run of the same "
        "scenario (default FILE: the stack's own mapper snapshot, "
        "var/mapper/default.snapshot); without it the map starts empty",
    )
    up.add_argument("--router", action="append", default=None, metavar="ENDPOINT")
    up.add_argument("--api-port", type=int, default=None)
    up.add_argument(
        "--no-goal",
        action="store_true",
        help="do not send the scenario's goal at start; wait for one (a click)",
    )
    up.set_defaults(fn=cmd_up)

    st = sub.add_parser("status", help="list services with state, pid, restarts, counters")
    st.add_argument("--api", default=DEFAULT_API)
    st.add_argument("--json", action="store_true")
    st.set_defaults(fn=cmd_status)

    for action in ("kill", "freeze", "resume", "restart", "delay"):
        p = sub.add_parser(action, help=f"{action} a service through the supervisor")
        p.add_argument("service")
        p.add_argument("--api", default=DEFAULT_API)
        if action == "delay":
            p.add_argument("--ms", type=int, required=True, help="delay per message, ms")
        if action in ("freeze", "delay"):
            p.add_argument("--seconds", type=float, default=None, help="undo after N s")
        p.set_defaults(fn=cmd_action, action=action)

    run = sub.add_parser("run", help="one closed-loop run of a scenario, with results")
    run.add_argument("scenario", help="shipped scenario name or path of a scenario file")
    # unset options take the scenario's [settings] defaults, then these defaults
    run.add_argument(
        "--map", choices=("semantic", "geometric"), default=None, help="CBF mode (default semantic)"
    )
    run.add_argument("--controller", choices=("cbf", "state"), default=None, help="default cbf")
    run.add_argument("--gamma", type=float, default=None, help="gamma_bar (default 0.1)")
    run.add_argument(
        "--planner",
        choices=("on", "off"),
        default=None,
        help="global planner (default on; off: the local MPC-CBF toward the goal only)",
    )
    run.add_argument(
        "--clock", choices=("lockstep", "realtime"), default=None, help="default lockstep"
    )
    run.add_argument("--seed", type=int, default=None, help="default 0")
    run.add_argument("--max-time", type=float, default=None, help="simulated seconds (default 60)")
    run.add_argument(
        "--classes",
        default=None,
        metavar="FILE",
        help="class table file (TOML) adding classes to the shipped table",
    )
    run.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="SERVICE.KEY=VALUE",
        help="one service setting, above the scenario's and the run's",
    )
    run.add_argument("--out", default=None, help="output directory (default runs/SCENARIO)")
    run.add_argument("--dashboard", action="store_true", help="also start the dashboard")
    run.add_argument("--record", action="store_true", help="also write run.mcap (the wire)")
    run.add_argument(
        "--resume-map",
        default=None,
        metavar="FILE",
        help="start from this mapper snapshot of an earlier run of the same "
        "scenario (e.g. DIR/mapper_snapshot.msgpack); default: an empty map",
    )
    run.add_argument("--noise", default=None, help="a preset of compose/noise.toml")
    run.set_defaults(fn=cmd_run)

    ev = sub.add_parser(
        "evaluate",
        help="many seeded episodes on generated scenes, with statistics and a report (on Dask)",
    )
    ev.add_argument("--families", default=None, help="aisle,gap,push,clutter,dead_end")
    ev.add_argument("--scenes-per-family", type=int, default=None)
    ev.add_argument("--seed", type=int, default=None)
    ev.add_argument(
        "--controllers",
        default=None,
        help="object-aware,naive,classic (with "
        "the planner); NAME-local runs NAME with --planner off",
    )
    ev.add_argument("--noise", default=None, help="nominal,high (compose/noise.toml)")
    ev.add_argument("--gamma", type=float, default=None, help="gamma_bar (default 0.03)")
    ev.add_argument("--workers", type=int, default=None, help="LocalCluster worker processes")
    ev.add_argument("--scheduler", default=None, help="tcp://HOST:PORT of a Dask scheduler")
    ev.add_argument("--out", default="runs/evaluation")
    ev.add_argument("--resume", action="store_true", help="continue the evaluation in --out")
    ev.add_argument("--batch-size", type=int, default=None, help="episodes per Dask task")
    ev.add_argument(
        "--time-limit-factor",
        type=float,
        default=None,
        help="time limit in multiples of the shortest path's time (default 4)",
    )
    ev.add_argument(
        "--dask-dashboard",
        action="store_true",
        default=None,
        help="Dask's dashboard on 127.0.0.1 (a free port; printed)",
    )
    ev.set_defaults(fn=cmd_evaluate)

    ex = sub.add_parser("experiments", help="the paper's experiment set, with a report")
    ex.add_argument("--out", default="runs/experiments")
    ex.add_argument("--only", default=None, help="comma-separated experiment numbers (1-4)")
    ex.add_argument("--seed", type=int, default=0)
    ex.add_argument("--max-time", type=float, default=60.0, help="simulated seconds per run")
    ex.add_argument(
        "--planner",
        choices=("on", "off"),
        default="on",
        help="global planner in every run (off: the paper's local-only setting)",
    )
    ex.set_defaults(fn=cmd_experiments)

    from services.recorder.commands import add_parsers as recorder_parsers

    recorder_parsers(sub)

    sc = sub.add_parser("scenes", help="generate seeded, solvable scenario files")
    sc.add_argument("--family", required=True, help="aisle | gap | push | clutter | dead_end")
    sc.add_argument("--count", type=int, default=1)
    sc.add_argument("--seed", type=int, default=0)
    sc.add_argument("--out", default="scenes", help="directory for <family>-<seed>-<k>.toml")
    sc.set_defaults(fn=cmd_scenes)

    sv = sub.add_parser("service", help="run one service in the foreground")
    sv.add_argument("name", choices=SERVICES)
    sv.add_argument("args", nargs=argparse.REMAINDER)
    sv.set_defaults(fn=cmd_service)
    return ap


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return int(args.fn(args))


if __name__ == "__main__":
    sys.exit(main())
