"""Which services hold their liveliness token, as a live view."""

from __future__ import annotations

import threading
import time

from services.bus.mailbox import Wakeup


class LivelinessView:
    """The set of services whose liveliness token is present (thread-safe)."""

    def __init__(self, prefix: str, wakeup: Wakeup | None = None) -> None:
        self._prefix = prefix
        self._alive: dict[str, float] = {}
        self._lock = threading.Lock()
        self._wakeup = wakeup
        self.changes = 0

    def _on_change(self, key: str, alive: bool) -> None:
        name = key[len(self._prefix) :] if key.startswith(self._prefix) else key
        with self._lock:
            if alive:
                self._alive[name] = time.monotonic()
            else:
                self._alive.pop(name, None)
            self.changes += 1
        if self._wakeup is not None:
            self._wakeup.set()

    def alive(self) -> set[str]:
        """Services whose liveliness token is alive now."""
        with self._lock:
            return set(self._alive)

    def is_alive(self, service: str) -> bool:
        """Whether ``service``'s liveliness token is alive now."""
        with self._lock:
            return service in self._alive
