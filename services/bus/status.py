"""Counters, rate and error reporting of one service (pure; published by the bus)."""

from __future__ import annotations

import collections
import logging
import threading
import time
from typing import Literal

ServiceState = Literal["starting", "running", "degraded", "stopping"]
LOGGED_REASONS = 1001
"""Distinct reasons a StatusReporter logs before it only counts them."""


class LogOnce:
    """Logs each distinct reason once, for the first ``limit`` reasons (thread-safe).

    A repeated fault does not flood the log; the callers count every occurrence themselves.
    """

    def __init__(self, logger: logging.Logger, limit: int) -> None:
        self._log = logger
        self._limit = limit
        self._seen: set[str] = set()
        self._lock = threading.Lock()

    def __call__(self, level: int, key: str, text: str | None = None) -> None:
        """Log ``text`` (default ``key``) at ``level`` unless ``key`` was logged before."""
        with self._lock:
            if key in self._seen or len(self._seen) >= self._limit:
                return
            self._seen.add(key)
        self._log.log(level, "%s (further occurrences are only counted)", text or key)

    def clear(self) -> None:
        """Forget the reasons logged (they are logged again once)."""
        with self._lock:
            self._seen.clear()


class StatusReporter:
    """Thread-safe counters plus an output rate over a sliding one-second window.

    Counter names used by the bus: ``received``, ``published``, ``rejected``, ``errors``,
    and per topic ``received.<suffix>``, ``rejected.<suffix>``. Services add their own.
    A rejection or error is logged once per distinct reason, then only counted.
    """

    def __init__(self, service: str, logger: logging.Logger | None = None) -> None:
        self.service = service
        self.state: ServiceState = "starting"
        self.last_error: str | None = None
        self._counters: collections.Counter[str] = collections.Counter()
        self._ticks: collections.deque[float] = collections.deque()
        self._lock = threading.Lock()
        self._log_once = LogOnce(logger or logging.getLogger(f"semnav.{service}"), LOGGED_REASONS)

    def clear(self) -> None:
        """Forget every counter, the rate and the last error (a node reset to fresh)."""
        with self._lock:
            self._counters.clear()
            self._ticks.clear()
            self.last_error = None
        self._log_once.clear()

    def count(self, name: str, n: int = 1) -> None:
        """Add ``n`` to the counter ``name``."""
        with self._lock:
            self._counters[name] += n

    def set(self, name: str, value: int) -> None:
        """Set a gauge-like counter (e.g. the last solve time in microseconds)."""
        with self._lock:
            self._counters[name] = value

    def tick(self, now: float | None = None) -> None:
        """Record one main-loop output (for ``rate_hz``)."""
        t = time.monotonic() if now is None else now
        with self._lock:
            self._ticks.append(t)
            self._trim(t)

    def reject(self, topic: str, reason: str) -> None:
        """A message on ``topic`` failed to decode or validate: count, log once."""
        self.count("rejected")
        self.count(f"rejected.{topic}")
        self._log_once(logging.WARNING, f"rejected {topic}: {reason}")

    def refuse(self, what: str, reason: str) -> None:
        """Count, keep and log once an input the service's own checks refused.

        An input the service's own checks refused (a goal, a grid, a settings update):
        count ``<what>_rejected``, keep the reason as ``last_error``, log once per reason.
        """
        self.count(f"{what}_rejected")
        text = f"{what} rejected: {reason}"
        with self._lock:
            self.last_error = text[:500]
        self._log_once(logging.WARNING, text)

    def error(self, where: str, exc: BaseException) -> None:
        """An exception in the service's own work: count, remember, log once per type."""
        self.count("errors")
        text = f"{where}: {type(exc).__name__}: {exc}"
        with self._lock:
            self.last_error = text[:500]
        self._log_once(logging.ERROR, f"{where}: {type(exc).__name__}", text)

    def _trim(self, now: float) -> None:
        while self._ticks and self._ticks[0] < now - 1.0:
            self._ticks.popleft()

    def rate_hz(self, now: float | None = None) -> float:
        """Outputs (:meth:`tick`) in the last second, Hz."""
        t = time.monotonic() if now is None else now
        with self._lock:
            self._trim(t)
            return float(len(self._ticks))

    def counters(self) -> dict[str, int]:
        """A copy of every counter."""
        with self._lock:
            return dict(self._counters)

    def get(self, name: str) -> int:
        """One counter (0 if never counted)."""
        with self._lock:
            return self._counters[name]
