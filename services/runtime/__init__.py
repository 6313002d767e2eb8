"""The start convention every service shares.

``python -m services.<name> [--connect EP]... [--listen EP]... [--namespace NS]
[--user NAME --password-file FILE] [--tls-root-ca FILE] [--config FILE]
[--set key=value]...`` builds the service's typed settings (defaults,
then the TOML file, then ``--set`` overrides with dotted keys), opens the bus, runs the
service's loop until SIGINT/SIGTERM, and closes the bus. Signal handlers only set the
stop event; the loop notices it.
"""

from __future__ import annotations

import argparse
import logging
import os
import signal
import sys
import threading
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from pydantic import ValidationError

from services.bus import BusConfig, open_bus
from services.bus.config import BusConfigError, read_password
from services.runtime.node import LiveNode, Node, ReactiveNode, serve, start_node
from services.runtime.reset import RESET_ENV, Resettable, RunFn, handed_over
from services.runtime.settings import (
    LiveSettings,
    S,
    ServiceSets,
    SettingsError,
    apply_override,
    build_settings,
    parse_sets,
    parse_value,
    toml_value,
    updated_settings,
    validation_reason,
)

__all__ = [
    "RESET_ENV",
    "LiveNode",
    "LiveSettings",
    "Node",
    "ReactiveNode",
    "ServiceSets",
    "SettingsError",
    "apply_override",
    "argument_parser",
    "build_settings",
    "bus_config",
    "handed_over",
    "parse_sets",
    "parse_value",
    "serve",
    "service_main",
    "start_node",
    "toml_value",
    "updated_settings",
    "validation_reason",
    "watch_parent",
]


def argument_parser(name: str, description: str) -> argparse.ArgumentParser:
    """The command line every service shares (module docstring)."""
    ap = argparse.ArgumentParser(prog=f"python -m services.{name}", description=description)
    ap.add_argument(
        "--connect",
        action="append",
        default=None,
        metavar="ENDPOINT",
        help="zenoh endpoint to connect to (default tcp/127.0.0.1:7447)",
    )
    ap.add_argument(
        "--listen",
        action="append",
        default=None,
        metavar="ENDPOINT",
        help="zenoh endpoint to listen on (default none)",
    )
    ap.add_argument("--namespace", default=None, help="key prefix (default semnav)")
    ap.add_argument("--user", default=None, help="zenoh user/password authentication: user")
    ap.add_argument(
        "--password-file",
        default=None,
        metavar="FILE",
        help="file whose first line is the user's password (never on the "
        "command line, where ps shows it)",
    )
    ap.add_argument(
        "--tls-root-ca",
        default=None,
        metavar="FILE",
        help="CA certificate (PEM) that verifies the router on tls/ endpoints",
    )
    ap.add_argument("--config", default=None, metavar="FILE", help="TOML settings file")
    ap.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        dest="overrides",
        help="override one setting (dotted keys for nested)",
    )
    ap.add_argument("--log-level", default="INFO")
    return ap


def bus_config(args: argparse.Namespace) -> BusConfig:
    """The bus settings of the command line; SettingsError for a bad combination."""
    kw: dict[str, Any] = {}
    if args.connect is not None:
        kw["connect"] = args.connect
    if args.listen is not None:
        kw["listen"] = args.listen
    if args.namespace is not None:
        kw["namespace"] = args.namespace
    if (args.user is None) != (args.password_file is None):
        raise SettingsError("--user and --password-file: give both or neither")
    if args.user is not None:
        kw["user"] = args.user
        kw["password"] = read_password(Path(args.password_file))
    if args.tls_root_ca is not None:
        kw["tls_root_ca"] = Path(args.tls_root_ca)
    return BusConfig(**kw)


def watch_parent(stop: threading.Event, period: float = 0.5) -> None:
    """Stop when the parent (the supervisor) dies.

    Stop when the parent (the supervisor) dies, so a SIGKILLed supervisor leaves no
    orphans. Polls getppid(): PR_SET_PDEATHSIG would follow the spawning *thread*.
    """
    parent = os.getppid()
    if parent == 1:
        return

    def watch() -> None:
        while not stop.wait(period):
            if os.getppid() != parent:
                stop.set()

    threading.Thread(target=watch, name="parent-watch", daemon=True).start()


def service_main(
    name: str,
    settings_model: type[S],
    run: RunFn[S],
    description: str,
    argv: Sequence[str] | None = None,
) -> int:
    """Parse the command line, open the bus, run ``run(bus, settings, stop)``.

    ``run`` is called again, with fresh settings, after every Reset/1
    (:mod:`services.runtime.reset`).
    """
    args = argument_parser(name, description).parse_args(argv)
    logging.basicConfig(
        level=args.log_level.upper(),
        format=f"%(asctime)s {name} %(levelname)s %(message)s",
        stream=sys.stderr,
    )
    log = logging.getLogger(f"semnav.{name}")
    try:
        settings = build_settings(settings_model, args.config, args.overrides)
        config = bus_config(args)
    except (SettingsError, BusConfigError, ValidationError) as exc:
        print(f"{name}: bad settings: {exc}", file=sys.stderr)
        return 2
    stop = threading.Event()

    def build(extra: Mapping[str, Any], from_defaults: bool) -> S:
        overrides = () if from_defaults else args.overrides
        return build_settings(settings_model, args.config, overrides, extra)

    def on_signal(signum: int, _frame: object) -> None:
        stop.set()

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    watch_parent(stop)
    with open_bus(name, config) as bus:
        log.info("up (namespace %s, connect %s)", config.namespace, config.connect)
        inherited = os.environ.pop(RESET_ENV, None)
        Resettable(bus, run, build, settings, stop, inherited).serve()
    log.info("stopped")
    return 0
