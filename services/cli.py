"""The ``semnav`` command line: one dispatcher over the services' sub-commands.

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

Each service's sub-commands live in its ``commands`` module (``add_parsers`` and the
commands): :mod:`services.runner.commands` (up, run, evaluate, experiments),
:mod:`services.supervisor.commands` (status, kill, freeze, resume, restart, delay),
:mod:`services.recorder.commands` (record, replay, info) and
:mod:`services.scenes.commands` (scenes); ``service`` is this module's.
"""

from __future__ import annotations

import argparse
import runpy
import sys

from services.foundation.registry import CONFIGURABLE
from services.runner import commands as runner_commands
from services.scenes import commands as scenes_commands
from services.supervisor import commands as supervisor_commands


def cmd_service(args: argparse.Namespace) -> int:
    """Run one service in the foreground (``python -m services.NAME ARGS...``)."""
    sys.argv = [f"services.{args.name}", *args.args]
    runpy.run_module(f"services.{args.name}", run_name="__main__", alter_sys=True)
    return 0


def build_parser() -> argparse.ArgumentParser:
    """``semnav``'s parser: every sub-command, in the order of its help."""
    ap = argparse.ArgumentParser(prog="semnav", description="semantically safe navigation stack")
    sub = ap.add_subparsers(dest="command", required=True)
    runner_commands.add_up_parser(sub)
    supervisor_commands.add_parsers(sub)
    runner_commands.add_parsers(sub)

    from services.recorder.commands import add_parsers as recorder_parsers

    recorder_parsers(sub)
    scenes_commands.add_parsers(sub)

    sv = sub.add_parser("service", help="run one service in the foreground")
    sv.add_argument("name", choices=CONFIGURABLE)
    sv.add_argument("args", nargs=argparse.REMAINDER)
    sv.set_defaults(fn=cmd_service)
    return ap


def main(argv: list[str] | None = None) -> int:
    """Parse ``argv`` (default: the process's), run the sub-command, return its exit code."""
    args = build_parser().parse_args(argv)
    return int(args.fn(args))


if __name__ == "__main__":
    sys.exit(main())
