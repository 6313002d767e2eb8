"""The only way services touch Zenoh: typed pub/sub, liveliness and status.

``open_bus(service, config)`` gives a :class:`Bus` on a real zenoh session; tests use
:class:`FakeBus` on a :class:`FakeHub` with the same interface.
"""

from __future__ import annotations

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


__all__ = [
    "DEFAULT_ENDPOINT",
    "Bus",
    "BusConfig",
    "FakeBus",
    "FakeHub",
    "Latest",
    "LivelinessView",
    "LogOnce",
    "Publisher",
    "Queue",
    "StatusReporter",
    "Wakeup",
    "latched_order",
    "open_bus",
]
