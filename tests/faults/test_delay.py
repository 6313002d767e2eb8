"""The output delay of fault injection: the bus obeys ``diag/delay/<service>`` (on a fake
bus, no zenoh), and the supervisor's ``POST /services/{name}/delay`` sends it."""

from __future__ import annotations

import subprocess
import sys
from collections.abc import Iterator

import httpx
import pytest

from schemas.keys import GOAL, delay_topic
from schemas.messages import Goal, SettingsUpdate
from services.bus import FakeBus, FakeHub
from services.bus.delay import OutputDelay
from services.foundation.stack import parse_stack
from services.supervisor.api import ApiServer
from services.supervisor.node import Supervisor
from tests.util import free_port, wait_for


class FakeClock:
    def __init__(self) -> None:
        self.now = 100.0
        self.slept: list[float] = []

    def __call__(self) -> float:
        return self.now

    def sleep(self, seconds: float) -> None:
        self.slept.append(seconds)
        self.now += seconds


def goal(x: float) -> Goal:
    return Goal(x=x, y=0.0, theta=None, tolerance=0.1, stamp=0.0)


def started(hub: FakeHub, service: str) -> tuple[FakeBus, FakeClock]:
    bus = FakeBus(service, hub)
    clock = FakeClock()
    bus.delay = OutputDelay(clock=clock, sleep=clock.sleep)
    bus.start()
    return bus, clock


def request(hub: FakeHub, service: str, **values: int | float | str | bool) -> None:
    ctl = FakeBus("supervisor", hub)
    ctl.publisher(delay_topic(service)).put(
        SettingsUpdate(service=service, values=dict(values), stamp=0.0)
    )


def test_every_put_waits_the_requested_delay_until_switched_off() -> None:
    hub = FakeHub()
    bus, clock = started(hub, "cbf")
    got = hub_listener(hub)
    pub = bus.publisher(GOAL)
    pub.put(goal(1.0))
    assert clock.slept == [] and bus.status.get("delay_ms") == 0
    request(hub, "cbf", delay_ms=300)
    assert bus.status.get("delay_ms") == 300
    for k in range(3):
        pub.put(goal(2.0 + k))
    assert clock.slept == [0.3, 0.3, 0.3]
    assert bus.status.get("delayed") == 3
    assert [g.x for g in got] == [1.0, 2.0, 3.0, 4.0]  # delayed, never dropped or reordered
    request(hub, "cbf", delay_ms=0)
    pub.put(goal(5.0))
    assert clock.slept == [0.3, 0.3, 0.3] and bus.status.get("delay_ms") == 0
    bus.close()


def hub_listener(hub: FakeHub) -> list[Goal]:
    listener = FakeBus("listener", hub)
    box = listener.queue(GOAL)
    out: list[Goal] = []
    orig = box._put

    def keep(item: Goal) -> None:
        out.append(item)
        orig(item)

    box._put = keep  # type: ignore[method-assign]
    return out


def test_a_timed_delay_switches_itself_off_and_the_gauge_follows() -> None:
    hub = FakeHub()
    bus, clock = started(hub, "perception")
    pub = bus.publisher(GOAL)
    request(hub, "perception", delay_ms=500, seconds=2.0)
    pub.put(goal(1.0))  # t = 100.0 -> 100.5
    pub.put(goal(1.0))  # t = 100.5 -> 101.0
    clock.now = 101.99
    pub.put(goal(1.0))  # still in force: -> 102.49
    assert clock.slept == [0.5, 0.5, 0.5]
    pub.put(goal(1.0))  # expired at 102.0
    assert clock.slept == [0.5, 0.5, 0.5]
    bus.publish_status()
    assert bus.status.get("delay_ms") == 0 and bus.status.get("delayed") == 3
    bus.close()


@pytest.mark.parametrize(
    ("target", "values", "why"),
    [
        ("cbf", {"delay_ms": -1}, "delay_ms"),
        ("cbf", {"delay_ms": 60_001}, "delay_ms"),
        ("cbf", {"delay_ms": 12.5}, "delay_ms"),
        ("cbf", {"delay_ms": 1e12}, "delay_ms"),
        ("cbf", {"delay_ms": True}, "delay_ms"),
        ("cbf", {"delay_ms": "300"}, "delay_ms"),
        ("cbf", {"delay_ms": 300, "seconds": 0.0}, "seconds"),
        ("cbf", {"delay_ms": 300, "seconds": 7200.0}, "seconds"),
        ("cbf", {"delay_ms": 300, "seconds": "3"}, "seconds"),
        ("cbf", {"delay_ms": 300, "gamma_bar": 0.1}, "unknown"),
        ("cbf", {"seconds": 3.0}, "missing"),
        ("mapper", {"delay_ms": 300}, "service"),
    ],
)
def test_malformed_requests_change_nothing_and_are_counted(
    target: str,
    values: dict[str, int | float | str | bool],
    why: str,
    caplog: pytest.LogCaptureFixture,
) -> None:
    hub = FakeHub()
    bus, clock = started(hub, "cbf")
    request(hub, "cbf", delay_ms=200)
    ctl = FakeBus("supervisor", hub)
    with caplog.at_level("WARNING"):
        ctl.publisher(delay_topic("cbf")).put(
            SettingsUpdate(service=target, values=values, stamp=0.0)
        )
    assert bus.status.get("diag_rejected") == 1
    assert any(why in r.getMessage() for r in caplog.records)
    bus.publisher(GOAL).put(goal(1.0))
    assert clock.slept == [0.2] and bus.status.get("delay_ms") == 200
    bus.close()


def test_a_bus_obeys_only_its_own_key_and_only_after_start() -> None:
    hub = FakeHub()
    a, clock_a = started(hub, "mapper")
    b = FakeBus("cbf", hub)
    clock_b = FakeClock()
    b.delay = OutputDelay(clock=clock_b, sleep=clock_b.sleep)
    request(hub, "cbf", delay_ms=400)  # b has not started: nobody listens on its key
    b.publisher(GOAL).put(goal(1.0))
    a.publisher(GOAL).put(goal(1.0))
    assert clock_a.slept == [] and clock_b.slept == []
    b.start()
    request(hub, "cbf", delay_ms=400)
    b.publisher(GOAL).put(goal(1.0))
    a.publisher(GOAL).put(goal(1.0))
    assert clock_b.slept == [0.4] and clock_a.slept == []


def test_the_real_sleep_holds_the_publisher_back() -> None:
    hub = FakeHub()
    bus = FakeBus("controller", hub)
    bus.start()
    got = hub_listener(hub)
    pub = bus.publisher(GOAL)
    pub.put(goal(0.0))
    request(hub, "controller", delay_ms=50)
    pub.put(goal(1.0))
    pub.put(goal(2.0))
    assert got[2].wall_time - got[1].wall_time >= 0.05  # stamped after the sleep
    assert bus.status.get("delayed") == 2
    bus.close()


STACK = """
name = "delay-api"
[[services]]
name = "cbf"
"""


@pytest.fixture
def supervised() -> Iterator[tuple[Supervisor, FakeHub, httpx.Client]]:
    """A supervisor whose bus is a fake one and whose 'cbf' child is a sleeping process,
    with its HTTP API on a free loopback port."""
    sup = Supervisor(parse_stack(STACK))
    hub = FakeHub()
    sup.bus = FakeBus("supervisor", hub)
    child = sup.children["cbf"]
    child.proc = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    child.state = "running"
    port = free_port()
    api = ApiServer(sup, "127.0.0.1", port)
    api.start()
    client = httpx.Client(base_url=f"http://127.0.0.1:{port}", timeout=10.0)

    def up() -> bool:
        try:
            return client.get("/health").status_code == 200
        except httpx.HTTPError:
            return False

    wait_for(up, 30.0, "the API")
    yield sup, hub, client
    client.close()
    api.stop()
    child.proc.kill()
    child.proc.wait()


def test_the_supervisor_api_sends_the_delay_to_the_service(
    supervised: tuple[Supervisor, FakeHub, httpx.Client],
) -> None:
    sup, hub, client = supervised
    cbf, clock = started(hub, "cbf")
    r = client.post("/services/cbf/delay", params={"ms": 600, "seconds": 3})
    assert r.status_code == 200 and r.json()["name"] == "cbf"
    assert cbf.status.get("delay_ms") == 600
    cbf.publisher(GOAL).put(goal(1.0))
    assert clock.slept == [0.6]
    clock.now += 3.0
    cbf.publisher(GOAL).put(goal(1.0))
    assert clock.slept == [0.6]
    assert client.post("/services/cbf/delay", params={"ms": 0}).status_code == 200
    assert any(" delay 600 ms for 3.0" in h for h in sup.children["cbf"].history)
    assert client.post("/services/nope/delay", params={"ms": 10}).status_code == 404
    assert client.post("/services/cbf/delay", params={"ms": -5}).status_code == 422
    assert client.post("/services/cbf/delay", params={"ms": 10, "seconds": 0}).status_code == 422
    assert client.post("/services/cbf/delay").status_code == 422
    assert cbf.status.get("diag_rejected") == 0
    sup.children["cbf"].proc.kill()  # type: ignore[union-attr]
    sup.children["cbf"].proc.wait()  # type: ignore[union-attr]
    assert client.post("/services/cbf/delay", params={"ms": 10}).status_code == 409
