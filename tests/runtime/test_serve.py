"""The node loop every reacting service runs (``services.runtime.serve``)."""

from __future__ import annotations

import threading

import pytest

from services.bus import FakeBus, FakeHub
from services.runtime import serve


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
