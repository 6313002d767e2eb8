"""``python -m services.supervisor --stack FILE``: run a stack in the foreground."""

from __future__ import annotations

import argparse
import logging
import sys

from pydantic import ValidationError

from schemas.messages import Goal
from services.foundation.stack import Stack, StackError, load_stack
from services.runtime import parse_value
from services.supervisor.forked import ForkServer


def main(argv: list[str] | None = None) -> int:
    """``python -m services.supervisor``: run a stack in the foreground; the exit code."""
    ap = argparse.ArgumentParser(prog="python -m services.supervisor", description=__doc__)
    ap.add_argument("--stack", default="default", help="shipped stack name or TOML path")
    ap.add_argument(
        "--router",
        action="append",
        default=None,
        metavar="ENDPOINT",
        help="override the router's listen endpoint(s)",
    )
    ap.add_argument("--api-port", type=int, default=None)
    ap.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="SERVICE.KEY=VALUE",
        help="override one service setting, e.g. simulator.scenario=narrow_gap",
    )
    ap.add_argument(
        "--goal",
        default=None,
        metavar="X,Y[,THETA]",
        help="publish this goal (world frame, m, rad) once the bus is open; the "
        "goal key is latched, so the controller gets it whenever it starts",
    )
    ap.add_argument("--goal-tolerance", type=float, default=0.2, help="of --goal, m")
    ap.add_argument("--log-level", default="INFO")
    args = ap.parse_args(argv)
    try:
        stack = load_stack(args.stack)
        apply_overrides(stack, args.set)
    except (StackError, ValueError) as exc:
        print(f"semnav: {exc}", file=sys.stderr)
        return 2
    try:
        goal = None if args.goal is None else parse_goal(args.goal, args.goal_tolerance)
    except ValueError as exc:
        print(f"semnav: {exc}", file=sys.stderr)
        return 2
    if args.router:
        stack.router.listen = args.router
    if args.api_port is not None:
        stack.api.port = args.api_port
    return serve(stack, goal, args.log_level)


def serve(stack: Stack, goal: Goal | None = None, log_level: str = "INFO") -> int:
    """Run ``stack`` (its overrides applied) in the foreground, ``goal`` sent at start.

    What ``python -m services.supervisor`` and ``semnav up`` run once their options are
    read: the supervisor's log, the fork server, then :func:`run_stack`; the exit code.
    """
    logging.basicConfig(
        level=log_level.upper(), format="%(asctime)s supervisor %(levelname)s %(message)s"
    )
    if stack.preload:
        # Its preload (the services' imports) then overlaps the supervisor's own.
        ForkServer(s.python_module for s in stack.services).start()
    return run_stack(stack, goal)


def parse_goal(text: str, tolerance: float) -> Goal:
    """``X,Y`` or ``X,Y,THETA`` (m, m, rad) into a Goal/1; ValueError naming the option."""
    try:
        values = [float(v) for v in text.split(",")]
    except ValueError:
        raise ValueError(f"--goal {text!r}: expected X,Y or X,Y,THETA (numbers)") from None
    if len(values) not in (2, 3):
        raise ValueError(f"--goal {text!r}: expected X,Y or X,Y,THETA")
    try:
        return Goal(
            x=values[0],
            y=values[1],
            theta=values[2] if len(values) == 3 else None,
            tolerance=tolerance,
        )
    except ValidationError as exc:
        raise ValueError(
            f"--goal {text!r} / --goal-tolerance {tolerance}: {exc.errors()[0]['msg']}"
        ) from None


def apply_overrides(stack: Stack, items: list[str]) -> None:
    """``SERVICE.KEY=VALUE`` items into the services' ``set`` tables."""
    for item in items:
        key, sep, value = item.partition("=")
        svc, dot, field = key.partition(".")
        if not sep or not dot or not field:
            raise ValueError(f"--set {item!r}: expected SERVICE.KEY=VALUE")
        try:
            stack.service(svc).set[field] = parse_value(value)
        except KeyError:
            raise ValueError(f"--set {item!r}: no service {svc!r} in the stack") from None


def run_stack(stack: Stack, goal: Goal | None = None) -> int:
    """Run the stack and its HTTP API until SIGINT/SIGTERM; publish ``goal`` at start."""
    # Imported here, after the fork server started, so its preload overlaps these imports.
    from services.supervisor.api import ApiServer
    from services.supervisor.node import StartError, Supervisor

    sup = Supervisor(stack, goal=goal)
    sup.install_signal_handlers()
    api: ApiServer | None = None
    try:
        api = ApiServer(sup, stack.api.host, stack.api.port)
        sup.open()
    except StartError as exc:
        if api is not None:
            api.stop()
        sup.shutdown()
        print(f"semnav: {exc}", file=sys.stderr)
        return 1
    api.start()
    names = [s.name for s in stack.services]
    where = ""
    if "dashboard" in names:
        d = stack.service("dashboard").set
        where = f"dashboard http://{d.get('host', '127.0.0.1')}:{d.get('port', 8080)}, "
    print(
        f"semnav: stack {stack.name!r} ({', '.join(names)}): {where}"
        f"API http://{stack.api.host}:{api.port}/services, "
        f"router {', '.join(stack.router.listen)}; Ctrl-C stops everything",
        flush=True,
    )
    try:
        sup.run()
    finally:
        api.stop()
    return 1 if api.failed else 0


if __name__ == "__main__":
    sys.exit(main())
