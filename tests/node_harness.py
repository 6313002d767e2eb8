"""One harness for every service's node tests: the node in a thread on a FakeHub, and
peer buses that play the services around it.

    with NodeHarness("cbf", lambda bus: CbfNode(bus, settings)) as h:
        grids = h.peer("dashboard").queue(CBF_GRID, maxlen=100)
        h.publish("mapper", OBJECTS, library)
        grid = wait_for(grids.take, 10.0, "grid")

The node must offer ``run(stop: threading.Event)``; ``close()`` is called if it has one.
Peers are started (liveliness, status) unless ``start=False``; the node's own bus is
started by the harness only when ``start_bus`` is True (nodes that start their bus
themselves, in ``run``, need False).
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from typing import Any, Generic, Protocol, Self, TypeVar

from schemas.keys import Topic, settings_topic
from schemas.messages import Message, SettingsUpdate
from services.bus import BusConfig, FakeBus, FakeHub, Publisher


class Runnable(Protocol):
    """What the harness runs in its thread: a service loop until ``stop`` is set."""

    def run(self, stop: threading.Event) -> None: ...


N = TypeVar("N", bound=Runnable)
M = TypeVar("M", bound=Message)


class NodeHarness(Generic[N]):
    """A node under test on a fake hub, with named peer buses."""

    def __init__(
        self,
        service: str,
        make: Callable[[FakeBus], N],
        config: BusConfig | None = None,
        start_bus: bool = True,
    ) -> None:
        self.hub = FakeHub()
        self.service = service
        self.bus = FakeBus(service, self.hub, config)
        self._peers: dict[str, FakeBus] = {}
        self._pubs: dict[tuple[str, str], Publisher[Any]] = {}
        self.node: N = make(self.bus)
        if start_bus:
            self.bus.start()
        self.stop = threading.Event()
        run: Callable[[threading.Event], None] = self.node.run
        self.thread = threading.Thread(target=run, args=(self.stop,), daemon=True)

    def peer(self, name: str, start: bool = True) -> FakeBus:
        """The bus of a fake service ``name`` on the same hub (made on first use)."""
        if name not in self._peers:
            bus = FakeBus(name, self.hub)
            if start:
                bus.start()
            self._peers[name] = bus
        return self._peers[name]

    def publish(self, peer: str, topic: Topic[M], msg: M) -> M:
        """Publish ``msg`` on ``topic`` from ``peer``; returns it as stamped."""
        key = (peer, topic.suffix)
        if key not in self._pubs:
            self._pubs[key] = self.peer(peer).publisher(topic)
        pub: Publisher[M] = self._pubs[key]
        return pub.put(msg)

    def update(
        self, values: dict[str, Any], service: str | None = None, peer: str = "dashboard"
    ) -> SettingsUpdate:
        """A live SettingsUpdate/1 for the node (or for ``service``, to test refusal)."""
        msg = SettingsUpdate(service=service or self.service, values=values)
        return self.publish(peer, settings_topic(self.service), msg)

    def counter(self, name: str) -> int:
        """One of the node's status counters."""
        return self.bus.status.get(name)

    @property
    def state(self) -> str:
        """The node's status state."""
        return self.bus.status.state

    def __enter__(self) -> Self:
        self.thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop.set()
        self.thread.join(10.0)
        alive = self.thread.is_alive()
        close = getattr(self.node, "close", None)
        if callable(close):
            close()
        for bus in (*self._peers.values(), self.bus):
            if not bus.closed:
                bus.close()
        assert not alive, f"{self.service} node did not stop within 10 s"
