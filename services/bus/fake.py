"""An in-memory bus with the real bus's interface, for unit tests of service nodes.

Payloads go through the real codec, so a node tested on a FakeBus sees exactly what it
would decode from the wire. Delivery is synchronous, in the publisher's thread.
"""

from __future__ import annotations

import fnmatch
import threading
from collections.abc import Callable

from services.bus.config import BusConfig
from services.bus.core import Bus, RawSink


class FakeHub:
    """The shared 'network' of several FakeBus instances."""

    def __init__(self) -> None:
        self._subs: list[tuple[str, Callable[[str, bytes], None]]] = []
        self._tokens: set[str] = set()
        self._watchers: list[tuple[str, Callable[[str, bool], None]]] = []
        self._lock = threading.Lock()
        self.sent: list[tuple[str, bytes]] = []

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

    def subscribe(self, pattern: str, cb: Callable[[str, bytes], None]) -> None:
        with self._lock:
            self._subs.append((pattern, cb))

    def token(self, key: str, alive: bool) -> None:
        with self._lock:
            (self._tokens.add if alive else self._tokens.discard)(key)
            watchers = [cb for pat, cb in self._watchers if self._match(pat, key)]
        for cb in watchers:
            cb(key, alive)

    def watch(self, pattern: str, cb: Callable[[str, bool], None]) -> None:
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

    def _declare_publisher(self, key: str) -> RawSink:
        return lambda payload: self.hub.put(key, bytes(payload))

    def _declare_subscriber(self, key_expr: str, on_payload: Callable[[str, bytes], None]) -> None:
        self.hub.subscribe(key_expr, on_payload)

    def _declare_token(self, key: str) -> None:
        self._tokens.append(key)
        self.hub.token(key, True)

    def _watch_liveliness(self, key_expr: str, on_change: Callable[[str, bool], None]) -> None:
        self.hub.watch(key_expr, on_change)

    def _close_transport(self) -> None:
        for key in self._tokens:
            self.hub.token(key, False)
