"""The ``semnav`` command line.

    semnav up [--stack FILE] [--scenario NAME] [--set SERVICE.KEY=VALUE]...
    semnav status
    semnav kill|freeze|resume|restart SERVICE [--seconds N]
    semnav delay SERVICE --ms N [--seconds S]   delay everything SERVICE publishes
    semnav service NAME [ARGS...]        run one service in the foreground
    semnav experiments [--out DIR] [--only 1,2,3,4] [--seed N]
    semnav scenes --family F --count N --seed S --out DIR    generated scenario files
    semnav run SCENARIO [--map semantic|geometric] [--controller cbf|state] [--gamma G]
               [--clock lockstep|realtime] [--seed N] [--max-time S] [--out DIR] [--dashboard]
               [--noise nominal|high] [--set SERVICE.KEY=VALUE]...
    semnav evaluate [--families F,..] [--scenes-per-family N] [--seed S] [--controllers C,..]
               [--noise N,..] [--workers W] [--scheduler tcp://HOST:PORT] [--out DIR] [--resume]
"""

from __future__ import annotations

import argparse
import json
import runpy
import sys
from typing import Any

DEFAULT_API = "http://127.0.0.1:7450"
SERVICES = ("simulator", "perception", "mapper", "cbf", "controller", "dashboard", "supervisor")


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


def cmd_up(args: argparse.Namespace) -> int:
    from services.supervisor.__main__ import main as supervisor_main

    argv = ["--stack", args.stack]
    for ep in args.router or []:
        argv += ["--router", ep]
    if args.api_port is not None:
        argv += ["--api-port", str(args.api_port)]
    sets = list(args.set)
    if args.scenario:
        sets.append(f"simulator.scenario={args.scenario}")
    for s in sets:
        argv += ["--set", s]
    return supervisor_main(argv)


def cmd_status(args: argparse.Namespace) -> int:
    rows = _api("GET", f"{args.api}/services")
    if args.json:
        print(json.dumps(rows, indent=2))
        return 0
    print(f"{'service':12s} {'state':9s} {'alive':5s} {'pid':>7s} {'restarts':>8s} "
          f"{'rate Hz':>7s} {'rejected':>8s}  last error")
    for r in rows:
        st = r.get("last_status") or {}
        counters = st.get("counters") or {}
        print(f"{r['name']:12s} {r['state']:9s} {'yes' if r['alive'] else 'no':5s} "
              f"{r['pid'] or '-':>7} {r['restarts']:>8d} {st.get('rate_hz', 0.0):>7.1f} "
              f"{counters.get('rejected', 0):>8d}  {st.get('last_error') or ''}")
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


def cmd_run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from services.runner.config import RunSettings
    from services.runner.evaluation.config import noise_sets
    from services.runner.node import Run
    from services.runtime import SettingsError, parse_value
    from services.simulator.errors import ScenarioError

    out = Path(args.out) if args.out else Path("runs") / Path(args.scenario).stem
    try:
        sets = noise_sets(args.noise) if args.noise else {}
    except SettingsError as exc:
        raise SystemExit(f"semnav run: --noise: {exc}") from None
    for item in args.set:
        key, eq, value = item.partition("=")
        svc, dot, field = key.partition(".")
        if not eq or not dot or not field:
            raise SystemExit(f"semnav run: --set {item!r}: expected SERVICE.KEY=VALUE")
        sets.setdefault(svc, {})[field] = parse_value(value)
    settings = RunSettings(scenario=args.scenario, map=args.map, controller=args.controller,
                           gamma=args.gamma, clock=args.clock, seed=args.seed,
                           max_time=args.max_time, out=out, dashboard=args.dashboard,
                           set=sets)
    try:
        result = Run(settings).execute()
    except ScenarioError as exc:
        raise SystemExit(f"semnav: {exc}") from None
    print(f"{result['end_reason']}: time to goal {result['time_to_goal']}, collisions "
          f"{result['collisions']}, path {result['path_length']:.2f} m; results in {out}/")
    return 0 if result["collisions"] == 0 else 1


def cmd_experiments(args: argparse.Namespace) -> int:
    from pathlib import Path

    from services.runner.config import RunSettings
    from services.runner.experiments import RunOutcome, run_all
    from services.runner.node import Run

    out = Path(args.out)

    def run(label: str, settings: RunSettings) -> RunOutcome:
        settings = settings.model_copy(update={"out": out / label})
        print(f"== {label}: {settings.scenario}, {settings.map} map, {settings.controller}, "
              f"gamma {settings.gamma}", file=sys.stderr)
        r = Run(settings)
        summary = r.execute()
        assert r.record is not None
        return RunOutcome(label, settings, summary, r.record, r.grids)

    only = {int(x) for x in args.only.split(",")} if args.only else None
    base = RunSettings(scenario="corridor", seed=args.seed, max_time=args.max_time, out=out)
    report = run_all(run, out, base, only)
    print(f"report: {report}")
    return 0


def cmd_evaluate(args: argparse.Namespace) -> int:
    from pathlib import Path

    from pydantic import ValidationError

    from services.runner.evaluation.config import EvaluationSettings
    from services.runner.evaluation.evaluate import EvaluationError, evaluate
    from services.runtime import validation_reason

    given = {k: v for k, v in {
        "families": args.families, "scenes_per_family": args.scenes_per_family,
        "seed": args.seed, "controllers": args.controllers, "noise": args.noise,
        "gamma": args.gamma, "workers": args.workers, "scheduler": args.scheduler,
        "out": Path(args.out), "resume": args.resume, "batch_size": args.batch_size,
        "time_limit_factor": args.time_limit_factor, "dashboard": args.dask_dashboard,
    }.items() if v is not None}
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
    up.add_argument("--scenario", default=None, help="scenario name or path for the simulator")
    up.add_argument("--set", action="append", default=[], metavar="SERVICE.KEY=VALUE")
    up.add_argument("--router", action="append", default=None, metavar="ENDPOINT")
    up.add_argument("--api-port", type=int, default=None)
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
    run.add_argument("--map", choices=("semantic", "geometric"), default="semantic")
    run.add_argument("--controller", choices=("cbf", "state"), default="cbf")
    run.add_argument("--gamma", type=float, default=0.1)
    run.add_argument("--clock", choices=("lockstep", "realtime"), default="lockstep")
    run.add_argument("--seed", type=int, default=0)
    run.add_argument("--max-time", type=float, default=60.0, help="simulated seconds")
    run.add_argument("--out", default=None, help="output directory (default runs/SCENARIO)")
    run.add_argument("--dashboard", action="store_true", help="also start the dashboard")
    run.add_argument("--noise", default=None, help="a preset of compose/noise.toml")
    run.add_argument("--set", action="append", default=[], metavar="SERVICE.KEY=VALUE",
                     help="one service setting, e.g. simulator.depth_noise_sigma=0.02")
    run.set_defaults(fn=cmd_run)

    ev = sub.add_parser("evaluate", help="many seeded episodes on generated scenes, with "
                        "statistics and a report (on Dask)")
    ev.add_argument("--families", default=None, help="aisle,gap,push,clutter,dead_end")
    ev.add_argument("--scenes-per-family", type=int, default=None)
    ev.add_argument("--seed", type=int, default=None)
    ev.add_argument("--controllers", default=None, help="object-aware,naive,classic")
    ev.add_argument("--noise", default=None, help="nominal,high (compose/noise.toml)")
    ev.add_argument("--gamma", type=float, default=None, help="gamma_bar (default 0.03)")
    ev.add_argument("--workers", type=int, default=None, help="LocalCluster worker processes")
    ev.add_argument("--scheduler", default=None, help="tcp://HOST:PORT of a Dask scheduler")
    ev.add_argument("--out", default="runs/evaluation")
    ev.add_argument("--resume", action="store_true", help="continue the evaluation in --out")
    ev.add_argument("--batch-size", type=int, default=None, help="episodes per Dask task")
    ev.add_argument("--time-limit-factor", type=float, default=None,
                    help="time limit in multiples of the shortest path's time (default 4)")
    ev.add_argument("--dask-dashboard", action="store_true", default=None,
                    help="Dask's dashboard on 127.0.0.1 (a free port; printed)")
    ev.set_defaults(fn=cmd_evaluate)

    ex = sub.add_parser("experiments", help="the paper's experiment set, with a report")
    ex.add_argument("--out", default="runs/experiments")
    ex.add_argument("--only", default=None, help="comma-separated experiment numbers (1-4)")
    ex.add_argument("--seed", type=int, default=0)
    ex.add_argument("--max-time", type=float, default=60.0, help="simulated seconds per run")
    ex.set_defaults(fn=cmd_experiments)

    sc = sub.add_parser("scenes", help="generate seeded, solvable scenario files")
    sc.add_argument("--family", required=True,
                    help="aisle | gap | push | clutter | dead_end")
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
