"""``semnav run``, ``semnav experiments``, ``semnav evaluate`` and ``semnav up``.

Argument parsing and the commands, with their exit codes (README, "Running an
experiment").

What a command needs is imported when it runs, so that ``semnav --help`` starts fast.
"""

from __future__ import annotations

import argparse
import sys
from typing import Any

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
    """The exit code of one run from its run.json summary.

    A collision first (a run that hit something failed even if it got there), then the end
    reason.
    """
    if result.get("collisions", 0):
        return EXIT_COLLISION
    return {
        "goal_reached": EXIT_OK,
        "collision": EXIT_COLLISION,
        "timeout": EXIT_TIMEOUT,
        "stuck": EXIT_STUCK,
    }.get(str(result.get("end_reason")), EXIT_INVALID)


def run_settings(args: argparse.Namespace) -> Any:
    """``semnav run``'s RunSettings, from the command line.

    ``semnav run``'s RunSettings: only what the command line gives is set (the rest
    defaults to the scenario's [settings], then RunSettings' defaults).
    """
    from pathlib import Path

    from services.runner.config import RunSettings
    from services.runner.evaluation.config import noise_sets
    from services.runtime import SettingsError, parse_sets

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
    try:
        given_sets = parse_sets(args.set)
    except SettingsError as exc:
        raise SystemExit(f"semnav: {exc}") from None
    for svc, values in given_sets.items():
        sets.setdefault(svc, {}).update(values)
    if args.record:
        given["record"] = True
    if args.figures != "all":
        given["figures"] = args.figures
    if args.resume_map is not None:
        given["resume_map"] = Path(args.resume_map)
    return RunSettings(scenario=args.scenario, out=out, dashboard=args.dashboard, set=sets, **given)


def cmd_run(args: argparse.Namespace) -> int:
    """``semnav run``: one closed-loop run; prints its outcome, returns its exit code."""
    from pydantic import ValidationError

    from schemas.classes import ClassTableError
    from schemas.snapshot import SnapshotHeaderError
    from services.foundation.errors import ScenarioError
    from services.runner.checks import check_service_settings
    from services.runner.run import Run
    from services.runtime import SettingsError, validation_reason

    try:
        settings = run_settings(args)
        try:
            run = Run(settings)
            check_service_settings(run.settings, run.scenario, run.out)
        except SettingsError as exc:
            raise SystemExit(f"semnav run: {exc}") from None
        result = run.execute()
    except ValidationError as exc:
        raise SystemExit(f"semnav run: {validation_reason(exc)}") from None
    except (ScenarioError, ClassTableError) as exc:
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
    """``semnav experiments``: the paper's experiment set and its report."""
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
    """``semnav evaluate``: generated scenes, many episodes, statistics and a report."""
    from pathlib import Path

    from pydantic import ValidationError

    from services.runner.evaluation.config import EvaluationSettings
    from services.runner.evaluation.evaluate import EvaluationError, evaluate
    from services.runtime import SettingsError, parse_sets, validation_reason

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
            "fresh_stacks": args.fresh_stacks,
            "record": args.record,
            "figures": args.figures,
        }.items()
        if v is not None
    }
    try:
        given["set"] = parse_sets(args.set)
    except SettingsError as exc:
        raise SystemExit(f"semnav evaluate: {exc}") from None
    try:
        settings = EvaluationSettings(**given)
    except ValidationError as exc:
        raise SystemExit(f"semnav evaluate: {validation_reason(exc)}") from None
    try:
        summary = evaluate(settings)
    except EvaluationError as exc:
        raise SystemExit(f"semnav evaluate: {exc}") from None
    except KeyboardInterrupt:
        return 130
    print(f"{summary['episodes']} episodes; report {settings.out / 'report.md'}")
    return 0


def cmd_up(args: argparse.Namespace) -> int:
    """``semnav up``: the stack under the supervisor, in the foreground (:mod:`.up`)."""
    from services.runner.up import up

    return up(args)


def add_set_option(parser: argparse.ArgumentParser, meaning: str) -> None:
    """``--set SERVICE.KEY=VALUE`` (repeatable, into ``args.set``) on ``parser``."""
    parser.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="SERVICE.KEY=VALUE",
        help=f"{meaning} (repeatable)",
    )


def add_classes_option(parser: argparse.ArgumentParser) -> None:
    """``--classes FILE`` (into ``args.classes``) on ``parser``."""
    parser.add_argument(
        "--classes",
        default=None,
        metavar="FILE",
        help="class table file (TOML) adding classes to the shipped table",
    )


def add_up_parser(sub: Any) -> None:
    """``up``, on ``semnav``'s subparsers (first in its help, before the supervisor's)."""
    up = sub.add_parser("up", help="start the stack under the supervisor (foreground)")
    up.add_argument("--stack", default="default", help="shipped stack name or TOML path")
    up.add_argument(
        "--scenario",
        default=None,
        help="scenario name or path for the simulator "
        "(its [settings] defaults go to the stack's services)",
    )
    add_classes_option(up)
    add_set_option(up, "one service setting, above the stack file's and the scenario's")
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


def add_parsers(sub: Any) -> None:
    """``run``, ``evaluate`` and ``experiments``, on ``semnav``'s subparsers."""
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
    add_classes_option(run)
    add_set_option(run, "one service setting, above the scenario's and the run's")
    run.add_argument("--out", default=None, help="output directory (default runs/SCENARIO)")
    run.add_argument("--dashboard", action="store_true", help="also start the dashboard")
    run.add_argument("--record", action="store_true", help="also write run.mcap (the wire)")
    run.add_argument(
        "--figures",
        choices=["all", "top_down", "failures"],
        default="all",
        help="figures at the end: all, only top_down.png (faster), or top_down.png only "
        "if the goal is not reached",
    )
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
    ev.add_argument(
        "--record",
        choices=("none", "failures", "all"),
        default=None,
        help="keep each episode's run.mcap: for the failed episodes only, or all (default none)",
    )
    ev.add_argument(
        "--figures",
        choices=("failures", "all"),
        default=None,
        help="draw each episode's top_down.png: for the failed episodes only (default), or all",
    )
    ev.add_argument(
        "--fresh-stacks",
        action="store_true",
        default=None,
        help="start a stack per episode instead of resetting one per task over the wire "
        "(same results, slower)",
    )
    add_set_option(
        ev,
        "a setting of every episode's stack, e.g. controller.qp_backend=condensed_daqp; "
        "checked before any episode runs",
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
