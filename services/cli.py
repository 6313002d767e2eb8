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
    from services.runner.node import Run
    from services.simulator.errors import ScenarioError

    out = Path(args.out) if args.out else Path("runs") / Path(args.scenario).stem
    settings = RunSettings(scenario=args.scenario, map=args.map, controller=args.controller,
                           gamma=args.gamma, clock=args.clock, seed=args.seed,
                           max_time=args.max_time, out=out, dashboard=args.dashboard)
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
    run.set_defaults(fn=cmd_run)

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
