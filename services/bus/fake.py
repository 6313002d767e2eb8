"""An in-memory bus with the real bus's interface, for unit tests of service nodes.

Payloads go through the real codec, so a node tested on a FakeBus sees exactly what it
would decode from the wire. Delivery is synchronous, in the publisher's thread.
"""

from __future__ import annotations

import fnmatch
import itertools
import threading
from collections.abc import Callable

from services.bus.config import BusConfig
from services.bus.core import Bus
from services.bus.publisher import RawSink

_PUBLISHER_IDS = itertools.count()


class FakeHub:
    """The shared 'network' of several FakeBus instances."""

    def __init__(self) -> None:
        self._subs: list[tuple[str, Callable[[str, bytes], None]]] = []
        self._tokens: set[str] = set()
        self._watchers: list[tuple[str, Callable[[str, bool], None]]] = []
        self._lock = threading.Lock()
        self.sent: list[tuple[str, bytes]] = []
        self._kept: dict[int, tuple[str, bytes]] = {}  # latched publisher id -> last payload

    @staticmethod
    def _match(pattern: str, key: str) -> bool:
        if pattern.endswith("/**"):
            return key.startswith(pattern[:-2]) or key == pattern[:-3]
        return fnmatch.fnmatchcase(key, pattern) and key.count("/") == pattern.count("/")

    def put(self, key: str, payload: bytes) -> None:
        """Deliver a raw payload to every matching subscriber (tests may call this)."""
        with self._lock:
            self.sent.append((key, payload))
            subs = [cb for pat, cb in self._subs if self._match(pat, key)]
        for cb in subs:
            cb(key, payload)

    def has_subscriber(self, key: str) -> bool:
        """Whether any subscription's pattern matches ``key``."""
        with self._lock:
            return any(self._match(pat, key) for pat, _ in self._subs)

    def subscribe(
        self, pattern: str, cb: Callable[[str, bytes], None], latched: bool = False
    ) -> None:
        """Subscribe; ``latched``: first deliver what every live latched publisher keeps."""
        with self._lock:
            self._subs.append((pattern, cb))
            kept = [kp for kp in self._kept.values() if self._match(pattern, kp[0])]
        if latched:
            for key, payload in kept:
                cb(key, payload)

    def unsubscribe(self, pattern: str, cb: Callable[[str, bytes], None]) -> None:
        """Remove one subscription (its bus's scope ended)."""
        with self._lock:
            if (pattern, cb) in self._subs:
                self._subs.remove((pattern, cb))

    def keep(self, publisher: int, key: str, payload: bytes) -> None:
        """A latched publisher's last payload (what a late subscriber gets)."""
        with self._lock:
            self._kept[publisher] = (key, payload)

    def forget(self, publisher: int) -> None:
        """A latched publisher is gone (its bus closed): nobody serves its payload."""
        with self._lock:
            self._kept.pop(publisher, None)

    def token(self, key: str, alive: bool) -> None:
        """Declare (``alive``) or withdraw a liveliness token and tell the watchers."""
        with self._lock:
            (self._tokens.add if alive else self._tokens.discard)(key)
            watchers = [cb for pat, cb in self._watchers if self._match(pat, key)]
        for cb in watchers:
            cb(key, alive)

    def unwatch(self, pattern: str, cb: Callable[[str, bool], None]) -> None:
        """Stop calling ``cb`` on token changes (its bus's scope ended)."""
        with self._lock:
            if (pattern, cb) in self._watchers:
                self._watchers.remove((pattern, cb))

    def watch(self, pattern: str, cb: Callable[[str, bool], None]) -> None:
        """Call ``cb(key, alive)`` on token changes matching ``pattern``, now for present ones."""
        with self._lock:
            self._watchers.append((pattern, cb))
            present = [k for k in self._tokens if self._match(pattern, k)]
        for k in present:
            cb(k, True)


class FakeBus(Bus):
    """A bus on a :class:`FakeHub`."""

    def __init__(self, service: str, hub: FakeHub, config: BusConfig | None = None) -> None:
        super().__init__(service, config or BusConfig())
        self.hub = hub
        self._tokens: list[str] = []
        self._latched: list[int] = []

    def _declare_publisher(self, key: str, latched: bool = False) -> RawSink:
        if not latched:
            return lambda payload: self.hub.put(key, bytes(payload))
        ident = next(_PUBLISHER_IDS)
        self._latched.append(ident)
        self._own(lambda: self.hub.forget(ident))

        def sink(payload: bytes | bytearray) -> None:
            data = bytes(payload)
            self.hub.keep(ident, key, data)
            self.hub.put(key, data)

        return sink

    def _declare_subscriber(
        self, key_expr: str, on_payload: Callable[[str, bytes], None], latched: bool = False
    ) -> None:
        self.hub.subscribe(key_expr, on_payload, latched)
        self._own(lambda: self.hub.unsubscribe(key_expr, on_payload))

    def _matching(self, key: str) -> bool | None:
        return self.hub.has_subscriber(key)

    def _declare_token(self, key: str) -> None:
        self._tokens.append(key)
        self.hub.token(key, True)

    def _watch_liveliness(self, key_expr: str, on_change: Callable[[str, bool], None]) -> None:
        self.hub.watch(key_expr, on_change)
        self._own(lambda: self.hub.unwatch(key_expr, on_change))

    def _close_transport(self) -> None:
        for key in self._tokens:
            self.hub.token(key, False)
        for ident in self._latched:
            self.hub.forget(ident)
