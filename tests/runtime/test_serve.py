"""The node loop every reacting service runs (``services.runtime.serve``) and the node
skeleton around it (``ReactiveNode``, ``start_node``)."""

from __future__ import annotations

import threading

import pytest
from pydantic import BaseModel

from services.bus import FakeBus, FakeHub
from services.runtime import ReactiveNode, serve, start_node


def test_a_failing_step_is_counted_and_the_loop_goes_on_until_stop() -> None:
    bus = FakeBus("svc", FakeHub())
    stop = threading.Event()
    calls: list[int] = []

    def step() -> None:
        calls.append(len(calls))
        if len(calls) == 2:
            raise ValueError("bad input")
        if len(calls) == 4:
            stop.set()

    serve(bus, step, stop, poll_s=0.001)
    assert len(calls) == 4  # the second step raised, the third and fourth still ran
    assert bus.status.get("errors") == 1
    assert bus.status.last_error == "step: ValueError: bad input"
    bus.close()


def test_a_set_stop_runs_no_step() -> None:
    bus = FakeBus("svc", FakeHub())
    stop = threading.Event()
    stop.set()
    serve(bus, lambda: pytest.fail("stepped after stop"), stop, poll_s=0.001)
    bus.close()


class _Settings(BaseModel):
    rate: float = 1.0


class _Counter(ReactiveNode[_Settings]):
    """Counts its steps; stops after the third."""

    POLL_S = 0.001

    def __init__(self, bus: FakeBus, stop: threading.Event) -> None:
        super().__init__(bus, _Settings(rate=2.5))
        self.stop = stop
        self.steps = 0

    def describe(self) -> str:
        return f"rate {self.settings.rate:.1f} Hz"

    def step(self) -> None:
        self.steps += 1
        if self.steps == 3:
            self.stop.set()


def test_start_node_starts_the_bus_logs_the_line_and_serves_until_stop(
    caplog: pytest.LogCaptureFixture,
) -> None:
    bus = FakeBus("svc", FakeHub())
    stop = threading.Event()
    node = _Counter(bus, stop)
    assert node.bus is bus and node.settings.rate == 2.5
    before = bus.status.state
    assert before == "starting"
    with caplog.at_level("INFO", logger="semnav.svc"):
        start_node(bus, node, stop)
    assert node.steps == 3  # the loop of ReactiveNode ran the steps until stop
    assert bus.status.state == "running"  # started: alive, with its heartbeat
    assert [(r.name, r.getMessage()) for r in caplog.records] == [("semnav.svc", "rate 2.5 Hz")]
    bus.close()
