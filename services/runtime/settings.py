"""Typed settings of a service: built once at start, then changed only by live updates.

:func:`build_settings` validates defaults < the TOML file < ``--set key=value``
overrides; :class:`LiveSettings` applies SettingsUpdate/1 messages strictly (a refused
update names the field and changes nothing). Values on the command line are TOML
literals (:func:`parse_value`, :func:`toml_value`).
"""

from __future__ import annotations

import logging
import tomllib
from collections.abc import Callable, Collection, Mapping, Sequence
from pathlib import Path
from typing import Any, Generic, TypeVar

from pydantic import BaseModel, ValidationError

from schemas.keys import settings_topic
from schemas.messages import SettingsUpdate
from services.bus import Bus, Queue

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
    """``field: message`` for every error of a pydantic ValidationError, joined.

    A validator's own message comes without pydantic's ``Value error,`` in front.
    """
    return "; ".join(
        f"{'.'.join(str(p) for p in e['loc']) or '<settings>'}: "
        f"{str(e['msg']).removeprefix('Value error, ')}"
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
