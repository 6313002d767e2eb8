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
import tomllib
from abc import ABC, abstractmethod
from collections.abc import Callable, Collection, Mapping, Sequence
from pathlib import Path
from typing import Any, ClassVar, Generic, Protocol, TypeVar

from pydantic import BaseModel, ValidationError

from schemas.keys import settings_topic
from schemas.messages import SettingsUpdate
from services.bus import Bus, BusConfig, Queue, open_bus
from services.bus.config import BusConfigError, read_password
from services.runtime.reset import Resettable, RunFn

S = TypeVar("S", bound=BaseModel)


class SettingsError(ValueError):
    """Settings that do not validate; the message names the field."""


def toml_value(v: Any) -> str:
    """A TOML literal of a setting value.

    A TOML literal of a setting value: bool, int, float, str or path, and lists and
    tables (dicts) of them, as stack files and ``--set`` take them.
    """
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int | float):
        return repr(v)
    if isinstance(v, str | Path):
        return '"' + str(v).replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, list | tuple):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{ " + ", ".join(f'"{k}" = {toml_value(x)}' for k, x in v.items()) + " }"
    raise TypeError(f"cannot write {type(v).__name__} as TOML")


def parse_value(text: str) -> Any:
    """A ``--set`` value, parsed.

    A ``--set`` value: a TOML literal if it parses as one (number, bool, list,
    quoted string), else the raw string (so ``mode=geometric`` works unquoted).
    """
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


ServiceSets = dict[str, dict[str, Any]]
"""Per-service settings values: service -> {dotted key: value}."""


def parse_sets(items: Sequence[str]) -> ServiceSets:
    """``--set SERVICE.KEY=VALUE`` items as per-service values (each a :func:`parse_value`).

    Raises:
        SettingsError: an item that is not ``SERVICE.KEY=VALUE`` (named).
    """
    out: ServiceSets = {}
    for item in items:
        key, sep, value = item.partition("=")
        svc, dot, field = key.partition(".")
        if not sep or not dot or not svc or not field:
            raise SettingsError(f"--set {item!r}: expected SERVICE.KEY=VALUE")
        out.setdefault(svc, {})[field] = parse_value(value)
    return out


def apply_override(data: dict[str, Any], dotted: str, value: Any) -> None:
    """Set ``data[a][b]... = value`` for ``dotted = "a.b..."``, creating tables."""
    parts = dotted.split(".")
    if not all(parts):
        raise SettingsError(f"--set {dotted}: empty key segment")
    node = data
    for p in parts[:-1]:
        nxt = node.setdefault(p, {})
        if not isinstance(nxt, dict):
            raise SettingsError(f"--set {dotted}: {p} is not a table")
        node = nxt
    node[parts[-1]] = value


def validation_reason(exc: ValidationError) -> str:
    """``field: message`` for every error of a pydantic ValidationError, joined."""
    return "; ".join(
        f"{'.'.join(str(p) for p in e['loc']) or '<settings>'}: {e['msg']}"
        for e in exc.errors(include_url=False)
    )


def updated_settings(
    settings: S, values: Mapping[str, Any], live_keys: Collection[str] | None = None
) -> S:
    """``settings`` with dotted-key ``values`` applied, re-validated strictly.

    ``settings`` with the dotted-key ``values`` applied, re-validated strictly as a
    whole (``True`` is not a number, ``"0.5"`` not a float), for live SettingsUpdate/1.

    ``"Q.1": 2.0`` sets one element of a tuple setting, a string like ``"[1, 1, 0.5]"``
    a whole tuple.

    ``live_keys`` limits which top-level settings may change at runtime. Raises
    SettingsError naming the offending key or field; nothing is applied then.
    """
    data = settings.model_dump()
    for key, value in values.items():
        top = key.split(".", 1)[0]
        if live_keys is not None and top not in live_keys:
            known = top in type(settings).model_fields
            raise SettingsError(
                f"{key}: "
                + ("cannot change at runtime (restart the service)" if known else "unknown setting")
            )
        _override_live(data, key, value)
    try:
        return type(settings).model_validate(data, strict=True)
    except ValidationError as exc:
        raise SettingsError(validation_reason(exc)) from None


def _lookup(data: Mapping[str, Any], parts: list[str]) -> Any:
    node: Any = data
    for p in parts:
        if not isinstance(node, Mapping) or p not in node:
            return None
        node = node[p]
    return node


def _override_live(data: dict[str, Any], key: str, value: Any) -> None:
    """:func:`apply_override` for a live update, which also reaches into tuples.

    ``"Q.1": 2.0`` replaces one element of a tuple (list) setting; a string for a tuple
    setting is parsed as a TOML literal (``"Q": "[1, 1, 0.5]"``), as ``--set`` would.
    """
    parts = key.split(".")
    if len(parts) >= 2 and parts[-1].isdigit():
        container = _lookup(data, parts[:-1])
        if isinstance(container, list | tuple):
            index = int(parts[-1])
            if index >= len(container):
                raise SettingsError(f"{key}: index {index} out of range (length {len(container)})")
            items = list(container)
            items[index] = value
            apply_override(data, ".".join(parts[:-1]), tuple(items))
            return
    current = _lookup(data, parts)
    if isinstance(current, list | tuple) and isinstance(value, str):
        parsed = parse_value(value)
        apply_override(data, key, tuple(parsed) if isinstance(parsed, list) else parsed)
    else:
        apply_override(data, key, value)


class LiveSettings(Generic[S]):
    """A service's settings, changed at runtime only through SettingsUpdate/1.

    A service's settings, changed at runtime only through SettingsUpdate/1 on
    ``settings/<service>``, all or nothing, strictly (:func:`updated_settings`).

    ``live_keys`` limits which top-level settings may change while running. A refused
    update is counted (``settings_rejected``), kept as the status' ``last_error`` and
    logged once per reason; nothing of it is applied.
    """

    def __init__(
        self, bus: Bus, settings: S, live_keys: Collection[str] | None = None, maxlen: int = 64
    ) -> None:
        self.bus = bus
        self.current: S = settings
        self.live_keys = live_keys
        self.updates: Queue[SettingsUpdate] = bus.queue(settings_topic(bus.service), maxlen)

    def apply(self, update: SettingsUpdate, check: Callable[[S], None] | None = None) -> S | None:
        """``update`` applied: the new settings (also ``current``), or None if refused.

        ``check(new)`` may raise ValueError to refuse settings the service cannot use
        with its current state (e.g. a map that cannot be built with them).
        """
        values = dict(update.values)
        try:
            if update.service != self.bus.service:
                raise SettingsError(
                    f"service: update is for {update.service!r}, this is {self.bus.service!r}"
                )
            new = updated_settings(self.current, values, self.live_keys)
            if check is not None:
                check(new)
        except ValueError as exc:
            self.bus.status.refuse("settings", f"{values}: {exc}")
            return None
        old = self.current.model_dump()
        changed = {k: v for k, v in new.model_dump().items() if old[k] != v}
        self.current = new
        self.bus.status.count("settings_applied")
        logging.getLogger(f"semnav.{self.bus.service}").info(
            "settings applied: %s", changed or "no change"
        )
        return new

    def poll(self, check: Callable[[S], None] | None = None) -> S | None:
        """Apply every pending update in order; the newest applied settings, else None."""
        applied: S | None = None
        for update in self.updates.drain():
            applied = self.apply(update, check) or applied
        return applied


def build_settings(
    model: type[S],
    config_file: str | None = None,
    overrides: Sequence[str] = (),
    extra: Mapping[str, Any] | None = None,
) -> S:
    """Defaults < TOML file < ``key=value`` overrides < ``extra``, validated by ``model``.

    ``extra`` maps dotted keys to values already parsed (a Reset/1's settings).
    """
    data: dict[str, Any] = {}
    if config_file:
        path = Path(config_file)
        try:
            data = tomllib.loads(path.read_text())
        except OSError as exc:
            raise SettingsError(f"--config {path}: {exc.strerror}") from None
        except tomllib.TOMLDecodeError as exc:
            raise SettingsError(f"--config {path}: {exc}") from None
    for item in overrides:
        key, sep, text = item.partition("=")
        if not sep or not key:
            raise SettingsError(f"--set {item!r}: expected key=value")
        apply_override(data, key.strip(), parse_value(text.strip()))
    for key, value in (extra or {}).items():
        apply_override(data, key, value)
    try:
        return model.model_validate(data)
    except ValidationError as exc:
        raise SettingsError(f"{model.__name__}: {validation_reason(exc)}") from None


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


def serve(bus: Bus, step: Callable[[], None], stop: threading.Event, poll_s: float) -> None:
    """The loop of a node that reacts to its inputs.

    The loop of a node that reacts to its inputs: wait for the bus to wake it (or
    ``poll_s`` s), run ``step``, and count an exception of a step in the status
    (``errors``, ``last_error``) instead of going down; until ``stop`` is set.
    """
    while not stop.is_set():
        bus.wait(poll_s)
        if stop.is_set():
            break
        try:
            step()
        except Exception as exc:  # keep the service up; the error is counted
            bus.status.error("step", exc)


class Node(Protocol):
    """What a service's entry point serves (:func:`start_node`)."""

    def describe(self) -> str:
        """The start-up line of the log: what the node runs with."""
        ...

    def run(self, stop: threading.Event) -> None:
        """The service loop, until ``stop`` is set."""
        ...


class LiveNode(Generic[S]):
    """A node on ``bus`` whose settings change only through live updates (SettingsUpdate/1).

    ``live_keys``: the top-level settings that may change while running (all if None).
    """

    def __init__(self, bus: Bus, settings: S, live_keys: Collection[str] | None = None) -> None:
        self.bus = bus
        self.live = LiveSettings(bus, settings, live_keys)

    @property
    def settings(self) -> S:
        """The settings in force (the newest applied live update)."""
        return self.live.current


class ReactiveNode(LiveNode[S], ABC):
    """The skeleton of a node that reacts to its inputs: ``step`` handles what arrived.

    ``run`` is the loop :func:`serve` runs: ``step`` after every wake-up of the bus (or
    every ``POLL_S`` s), an exception of a step counted instead of taking the node down.
    """

    POLL_S: ClassVar[float] = 0.1
    """s: longest wait for the bus before the loop looks again (at ``stop``)."""

    @abstractmethod
    def step(self) -> None:
        """Handle everything that has arrived since the last step."""

    def run(self, stop: threading.Event) -> None:
        """The service loop (:func:`serve`) until ``stop`` is set."""
        serve(self.bus, self.step, stop, self.POLL_S)


def start_node(bus: Bus, node: Node, stop: threading.Event) -> None:
    """Start ``bus``, log the node's start-up line, serve ``node`` until ``stop`` is set.

    What a service's entry point does once its node is built; the line is logged as
    ``semnav.<service>``.
    """
    bus.start()
    logging.getLogger(f"semnav.{bus.service}").info("%s", node.describe())
    node.run(stop)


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
        Resettable(bus, run, build, settings, stop).serve()
    log.info("stopped")
    return 0
