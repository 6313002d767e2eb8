"""``semnav record``, ``semnav replay`` and ``semnav info``.

Argument parsing and the programmatic entry points (:func:`record`, :func:`replay_file`).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import signal
import sys
import tempfile
import threading
import time
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

import httpx

from services.bus import Bus, BusConfig, ConnectInterruptedError, connect_bus
from services.foundation.stack import DEFAULT_API
from services.recorder.config import RecorderSettings, ReplaySettings
from services.recorder.errors import RecordingError, SchemaMismatchError
from services.recorder.node import Recorder
from services.recorder.reader import FileInfo, format_info, info, read_raw
from services.recorder.replayer import Replayer
from services.recorder.schema_check import check_schemas
from services.recorder.stack import ReplayStack, replay_settings


def add_parsers(sub: Any) -> None:
    """The three subcommands, on ``semnav``'s subparsers."""
    rec = sub.add_parser("record", help="record a live stack into an MCAP file")
    rec.add_argument("out", help="output .mcap file")
    where = rec.add_mutually_exclusive_group()
    where.add_argument("--connect", default=None, metavar="EP", help="router endpoint")
    where.add_argument(
        "--api",
        default=None,
        metavar="URL",
        help=f"find the router through the supervisor (default {DEFAULT_API})",
    )
    rec.add_argument(
        "--keys",
        nargs="+",
        default=None,
        metavar="PATTERN",
        help="key patterns after the namespace (default everything but diag/**)",
    )
    rec.add_argument(
        "--duration",
        type=float,
        default=None,
        metavar="S",
        help="stop after S s of wall time (default: Ctrl-C)",
    )
    rec.add_argument("--no-viewer", action="store_true", help="no Foxglove viewer channels")
    rec.add_argument("--namespace", default=None)
    rec.add_argument("--compression", choices=("zstd", "lz4", "none"), default="zstd")
    rec.add_argument("--overwrite", action="store_true", help="replace an existing file")
    rec.set_defaults(fn=cmd_record)

    rp = sub.add_parser("replay", help="publish a recording's raw channels onto a stack")
    rp.add_argument("file", help="input .mcap file")
    rp.add_argument(
        "--connect",
        default=None,
        metavar="EP",
        help="replay into this router (default: start fresh perception, mapper, cbf, "
        "the planner if the recorded controller followed its path, and the controller, "
        "with the recorded settings)",
    )
    rp.add_argument("--keys", nargs="+", default=["sim/frame", "goal"], metavar="PATTERN")
    pace = rp.add_mutually_exclusive_group()
    pace.add_argument("--rate", type=float, default=1.0, help="1.0 = original timing")
    pace.add_argument(
        "--lockstep", action="store_true", help="next frame once the controller answered the last"
    )
    rp.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="SERVICE.KEY=VALUE",
        help="change a setting of the replay stack (own stack only)",
    )
    rp.add_argument(
        "--record",
        default=None,
        metavar="OUT.mcap",
        help="record what the stack does during the replay",
    )
    rp.add_argument("--force", action="store_true", help="replay although schemas differ")
    rp.set_defaults(fn=cmd_replay)

    inf = sub.add_parser("info", help="channels, counts, duration, scenario of a recording")
    inf.add_argument("file")
    inf.add_argument("--json", action="store_true")
    inf.set_defaults(fn=cmd_info)


# --- record -------------------------------------------------------------------------------


def router_of(api: str) -> tuple[list[str], str]:
    """(router endpoints, namespace) of the stack whose supervisor serves ``api``."""
    try:
        h = httpx.get(f"{api}/health", timeout=5.0).json()
    except (httpx.HTTPError, ValueError) as exc:
        raise RecordingError(f"cannot reach the supervisor at {api} ({exc})") from None
    if not h.get("router"):
        raise RecordingError(f"the supervisor at {api} does not say where its router is")
    return list(h["router"]), str(h.get("namespace", "semnav"))


def record(
    out: Path,
    bus: Bus,
    settings: RecorderSettings,
    stop: threading.Event,
    duration: float | None = None,
    metadata: Mapping[str, Mapping[str, str]] | None = None,
) -> dict[str, int]:
    """Record ``bus`` into an MCAP file until stopped or ``duration`` s passed.

    Record ``bus`` into ``out`` until ``stop`` is set or ``duration`` s passed; the
    bus is started (liveliness, status) once the recorder is subscribed.
    """
    rec = Recorder(bus, out, settings=settings, viewer=settings.viewer, metadata=metadata)
    rec.start()
    bus.start()
    deadline = None if duration is None else time.monotonic() + duration
    while not stop.is_set():
        left = 1.0 if deadline is None else deadline - time.monotonic()
        if left <= 0:
            break
        stop.wait(min(left, 1.0))
    return rec.stop()


@contextlib.contextmanager
def _signals_set(event: threading.Event) -> Iterator[None]:
    old = {s: signal.signal(s, lambda *_: event.set()) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for s, h in old.items():
            signal.signal(s, h)


def _connect(service: str, config: BusConfig, stop: threading.Event, command: str | None) -> Bus:
    """A bus to ``config``'s router, waited for until ``stop`` (or Ctrl-C).

    With ``command``, it says so on stderr if the router is not there yet. An ended wait
    is a RecordingError.
    """

    def waiting() -> None:
        print(
            f"{command}: waiting for a router at {', '.join(config.connect)} (Ctrl-C stops)",
            file=sys.stderr,
            flush=True,
        )

    try:
        return connect_bus(service, config, waiting=waiting if command else None, stop=stop)
    except ConnectInterruptedError as exc:
        raise RecordingError(str(exc)) from None


def cmd_record(args: argparse.Namespace) -> int:
    """``semnav record``: the wire of a live stack into ``args.out``; its exit code."""
    out = Path(args.out)
    # refused before reaching the stack; the recorder's exclusive create still guards a race
    if out.exists() and not args.overwrite:
        raise SystemExit(f"semnav: {out} exists (--overwrite replaces it)")
    ns = args.namespace
    if args.connect:
        endpoints = [args.connect]
    else:
        try:
            endpoints, found_ns = router_of(args.api or DEFAULT_API)
        except RecordingError as exc:
            raise SystemExit(f"semnav: {exc}") from None
        ns = ns or found_ns
    kw: dict[str, Any] = {
        "viewer": not args.no_viewer,
        "compression": args.compression,
        "overwrite": args.overwrite,
    }
    if args.keys:
        kw["keys"] = args.keys
    try:
        settings = RecorderSettings(**kw)
        config = BusConfig(connect=endpoints, namespace=ns or "semnav")
    except ValueError as exc:
        raise SystemExit(f"semnav: {exc}") from None
    stop = threading.Event()
    with _signals_set(stop):
        try:
            bus = _connect("recorder", config, stop, "semnav record")
        except RecordingError as exc:
            raise SystemExit(f"semnav record: {exc}") from None
        try:
            print(f"recording {', '.join(endpoints)} into {out}; Ctrl-C stops", file=sys.stderr)
            counts = record(out, bus, settings, stop, args.duration)
        except FileExistsError:
            raise SystemExit(f"semnav: {out} exists (--overwrite replaces it)") from None
        finally:
            bus.close()
    fi = info(out)
    print(
        f"{out}: {fi.messages} messages on {len(fi.channels)} channels, "
        f"{fi.duration_s:.1f} s, {fi.size_bytes / 1e6:.1f} MB; dropped {counts['dropped']}"
    )
    return 0


# --- replay -------------------------------------------------------------------------------


def recorded_settings(fi: FileInfo) -> dict[str, dict[str, Any]]:
    """The per-service settings of the run that wrote the file ({} if none)."""
    run = fi.metadata.get("semnav.run", {})
    try:
        sets = json.loads(run.get("service_settings", "{}"))
    except ValueError:
        raise RecordingError("semnav.run: service_settings is not JSON") from None
    if not isinstance(sets, dict):
        raise RecordingError("semnav.run: service_settings is not a map")
    return sets


def parse_sets(items: list[str]) -> dict[str, dict[str, Any]]:
    """``--set SERVICE.KEY=VALUE`` items as per-service settings (values as TOML literals)."""
    from services.runtime import SettingsError
    from services.runtime import parse_sets as parse

    try:
        return parse(items)
    except SettingsError as exc:
        raise RecordingError(str(exc)) from None


def replay_file(
    path: Path,
    settings: ReplaySettings,
    connect: str | None = None,
    sets: Mapping[str, Mapping[str, Any]] | None = None,
    record_to: Path | None = None,
    workdir: Path | None = None,
    stop: threading.Event | None = None,
    progress: bool = False,
) -> dict[str, Any]:
    """Replay the file at ``path`` into a bus; the counts of what was sent (and recorded).

    Replay ``path``; returns the replayer's counts and, with ``record_to``, the
    recorder's. Raises SchemaMismatchError (unless ``settings.force``) if the file's
    schemas differ from the installed ones, RecordingError if ``stop`` ends the wait for
    the router at ``connect``.
    """
    path = Path(path)
    fi = info(path)
    problems = check_schemas(fi.schemas)
    if problems and not settings.force:
        raise SchemaMismatchError(
            f"{path}: schemas differ from the installed ones "
            "(--force replays anyway):\n  " + "\n  ".join(problems)
        )
    ns = fi.metadata.get("semnav.recording", {}).get("namespace", "semnav")
    stop = stop or threading.Event()
    with contextlib.ExitStack() as ctx:
        if connect is None:
            wd = workdir or Path(ctx.enter_context(tempfile.TemporaryDirectory()))
            stack_sets = replay_settings(recorded_settings(fi), settings.lockstep, wd, sets)
            stack = ctx.enter_context(ReplayStack(wd, stack_sets, ns))
            connect = stack.endpoint
        elif sets:
            raise RecordingError("--set applies to the replay's own stack, not --connect")
        conf = BusConfig(connect=[connect], namespace=ns)
        rec: Recorder | None = None
        if record_to is not None:
            rbus = _connect("recorder", conf, stop, "semnav replay" if progress else None)
            ctx.callback(rbus.close)
            rec = Recorder(
                rbus,
                record_to,
                settings=RecorderSettings(overwrite=True),
                metadata={
                    "semnav.replay": {
                        "source": str(path.resolve()),
                        "settings": settings.model_dump_json(),
                        "sets": json.dumps(sets or {}),
                    },
                    **(
                        {"semnav.run": fi.metadata["semnav.run"]}
                        if "semnav.run" in fi.metadata
                        else {}
                    ),
                },
                clock="lockstep" if settings.lockstep else "",
            )
            rec.start()
        bus = _connect("replay", conf, stop, "semnav replay" if progress else None)
        ctx.callback(bus.close)
        say = (
            (lambda s: print(f"\rreplay: {s}", end="", file=sys.stderr, flush=True))
            if progress
            else None
        )
        replayer = Replayer(bus, settings, progress=say)
        bus.start()
        counts: dict[str, Any] = dict(replayer.run(read_raw(path), stop))
        if rec is not None:
            _settle(rec, stop)
            counts["recorder"] = rec.stop()
    return counts


def _settle(rec: Recorder, stop: threading.Event, quiet: float = 0.5, limit: float = 10.0) -> None:
    """Wait until the recorder has been quiet for ``quiet`` s, at most ``limit`` s.

    Wait until the recorder received nothing for ``quiet`` s (the stack's answers to the
    last replayed messages are in), at most ``limit`` s.
    """
    end = time.monotonic() + limit
    last, since = rec.counts["received"], time.monotonic()
    while time.monotonic() < end and not stop.is_set():
        stop.wait(0.1)
        now = rec.counts["received"]
        if now != last:
            last, since = now, time.monotonic()
        elif time.monotonic() - since >= quiet:
            return


def cmd_replay(args: argparse.Namespace) -> int:
    """``semnav replay``: a recording into a stack (its own, or one at ``--connect``)."""
    try:
        settings = ReplaySettings(
            keys=args.keys, lockstep=args.lockstep, rate=args.rate, force=args.force
        )
        sets = parse_sets(args.set)
    except (ValueError, RecordingError) as exc:
        raise SystemExit(f"semnav: {exc}") from None
    stop = threading.Event()
    try:
        with _signals_set(stop):
            counts = replay_file(
                Path(args.file),
                settings,
                connect=args.connect,
                sets=sets,
                record_to=Path(args.record) if args.record else None,
                stop=stop,
                progress=True,
            )
    except (RecordingError, FileNotFoundError) as exc:
        raise SystemExit(f"semnav: {exc}") from None
    print(file=sys.stderr)
    print(
        f"replayed {counts['published']} messages ({counts['frames']} frames), late steps "
        f"{counts['late_steps']}" + (f"; recorded into {args.record}" if args.record else "")
    )
    return 0


# --- info ---------------------------------------------------------------------------------


def cmd_info(args: argparse.Namespace) -> int:
    """``semnav info``: what a recording holds, as text or JSON."""
    try:
        fi = info(Path(args.file))
    except (OSError, RecordingError) as exc:
        raise SystemExit(f"semnav: {exc}") from None
    if args.json:
        print(json.dumps(fi.as_dict(), indent=2))
    else:
        print(format_info(fi))
    return 0
