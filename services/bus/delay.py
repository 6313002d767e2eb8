"""Output-delay fault injection, obeyed by every bus.

Fault injection (diagnostics): from :meth:`Bus.start` on, every bus obeys SettingsUpdate/1
messages on ``<ns>/diag/delay/<service>`` (``DELAY_SUFFIX``) with ``values``
``{"delay_ms": N}`` or ``{"delay_ms": N, "seconds": S}``: each later ``put`` of this bus
first sleeps N ms (0 = off), for S s of wall time if given. The sleep is in the
publisher's thread, so the service's loop is held up exactly like a slow service. The bus,
not the service, handles these (services validate their own settings and would reject an
unknown key); the supervisor's ``POST /services/{name}/delay`` sends them. Status: gauge
``delay_ms`` (the delay in force), counters ``delayed`` (messages held back) and
``diag_rejected`` (malformed delay requests, which change nothing).
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable
from typing import TypeGuard

from schemas.keys import MAX_DELAY_MS, MAX_DELAY_SECONDS
from schemas.messages import SettingsUpdate


class DiagError(ValueError):
    """A diagnostic (fault injection) request that cannot be applied; names the field."""


class OutputDelay:
    """The output delay in force on one bus (thread-safe; ``clock`` is monotonic seconds).

    ``set(ms, seconds)`` turns it on (``ms > 0``) or off (``ms == 0``); with ``seconds`` it
    switches itself off that long after the call. ``hold()`` is what a publisher does
    before each put: sleep the delay in force.
    """

    def __init__(
        self,
        clock: Callable[[], float] = time.monotonic,
        sleep: Callable[[float], None] = time.sleep,
    ) -> None:
        self._clock = clock
        self._sleep = sleep
        self._lock = threading.Lock()
        self._ms = 0
        self._until: float | None = None

    def set(self, ms: int, seconds: float | None = None) -> None:
        """Turn the delay on (``ms > 0``) or off (``ms == 0``), for ``seconds`` if given."""
        if not 0 <= ms <= MAX_DELAY_MS:
            raise DiagError(f"delay_ms: {ms} is not in [0, {MAX_DELAY_MS}]")
        if seconds is not None and not 0.0 < seconds <= MAX_DELAY_SECONDS:
            raise DiagError(f"seconds: {seconds} is not in (0, {MAX_DELAY_SECONDS}]")
        with self._lock:
            self._ms = ms
            self._until = None if seconds is None or ms == 0 else self._clock() + seconds

    @property
    def ms(self) -> int:
        """The delay in force now, ms (0 after an expiry)."""
        with self._lock:
            if self._until is not None and self._clock() >= self._until:
                self._ms, self._until = 0, None
            return self._ms

    def hold(self) -> float:
        """Sleep for the delay in force.

        Sleep for the delay in force (a publisher calls this before each put); returns
        the seconds slept (0.0 when off).
        """
        seconds = self.ms / 1e3
        if seconds > 0.0:
            self._sleep(seconds)
        return seconds

    @staticmethod
    def parse(update: SettingsUpdate, service: str) -> tuple[int, float | None]:
        """(ms, seconds) of a delay request for ``service``; DiagError if malformed."""
        if update.service != service:
            raise DiagError(f"service: request is for {update.service!r}, not {service!r}")
        unknown = set(update.values) - {"delay_ms", "seconds"}
        if unknown:
            raise DiagError(f"values: unknown key(s) {sorted(unknown)}")
        if "delay_ms" not in update.values:
            raise DiagError("values: delay_ms is missing")
        ms = update.values["delay_ms"]
        if not _is_number(ms) or ms != int(ms):
            raise DiagError(f"delay_ms: {ms!r} is not a whole number of ms")
        seconds = update.values.get("seconds")
        if seconds is not None and not _is_number(seconds):
            raise DiagError(f"seconds: {seconds!r} is not a finite number")
        return int(ms), None if seconds is None else float(seconds)


def _is_number(v: object) -> TypeGuard[int | float]:
    return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)
