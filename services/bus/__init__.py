"""The only way services touch Zenoh: typed pub/sub, liveliness and status.

``open_bus(service, config)`` gives a :class:`Bus` on a real zenoh session; tests use
:class:`FakeBus` on a :class:`FakeHub` with the same interface.
"""

from __future__ import annotations

import threading
from collections.abc import Callable

from services.bus.config import DEFAULT_ENDPOINT, BusConfig
from services.bus.core import Bus, latched_order
from services.bus.fake import FakeBus, FakeHub
from services.bus.liveliness import LivelinessView
from services.bus.mailbox import Latest, Queue, Wakeup
from services.bus.publisher import Publisher
from services.bus.status import LogOnce, StatusReporter


def open_bus(service: str, config: BusConfig) -> Bus:
    """Open a zenoh session for ``service`` (imports zenoh only when called)."""
    from services.bus.zenoh_bus import ZenohBus

    return ZenohBus(service, config)


class ConnectInterruptedError(RuntimeError):
    """A command line's wait for its router ended by Ctrl-C or its stop event."""


def connect_bus(
    service: str,
    config: BusConfig,
    *,
    waiting: Callable[[], None] | None = None,
    stop: threading.Event | None = None,
    patience: float = 1.0,
) -> Bus:
    """:func:`open_bus` for a command line: it says when it waits, and Ctrl-C ends the wait.

    A client's session waits for its router for as long as it takes (so that a client
    may start before the stack), inside zenoh, where Ctrl-C does not reach it. This opens
    the session in a daemon thread; after ``patience`` s without one it calls
    ``waiting()`` once (to say so). A KeyboardInterrupt, or ``stop`` being set, ends the
    wait with ConnectInterruptedError; the thread is left to the exiting process.
    """
    opened: list[Bus] = []
    failed: list[BaseException] = []
    done = threading.Event()

    def target() -> None:
        try:
            opened.append(open_bus(service, config))
        except BaseException as exc:  # handed to the caller below
            failed.append(exc)
        finally:
            done.set()

    threading.Thread(target=target, name=f"{service}-connect", daemon=True).start()
    endpoints = ", ".join(config.connect)
    try:
        if not done.wait(patience) and waiting is not None:
            waiting()
        while not done.wait(0.1):
            if stop is not None and stop.is_set():
                raise ConnectInterruptedError(f"stopped while waiting for a router at {endpoints}")
    except KeyboardInterrupt:
        raise ConnectInterruptedError(
            f"stopped while waiting for a router at {endpoints}"
        ) from None
    if failed:
        raise failed[0]
    return opened[0]


__all__ = [
    "DEFAULT_ENDPOINT",
    "Bus",
    "BusConfig",
    "ConnectInterruptedError",
    "FakeBus",
    "FakeHub",
    "Latest",
    "LivelinessView",
    "LogOnce",
    "Publisher",
    "Queue",
    "StatusReporter",
    "Wakeup",
    "connect_bus",
    "latched_order",
    "open_bus",
]
