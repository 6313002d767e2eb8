"""What the supervisor says of a service right after a kill or a restart: the state after
the signal, and no status of the process before (real child processes, no bus)."""

from __future__ import annotations

import sys
import time
from collections.abc import Iterator
from typing import Any

import pytest

from schemas.messages import ServiceStatus
from services.bus import Latest
from services.foundation.stack import ServiceSpec, parse_stack
from services.supervisor.node import Supervisor

STACK = """
name = "t"
preload = false
[[services]]
name = "cbf"
backoff_initial = 30.0
[[services]]
name = "ping"
module = "services.ping"
restart = "never"
"""


class Sleepers(Supervisor):
    """Every service is a process that does nothing until it is signalled.

    It sleeps, not waits for a signal, so that one a crashed test left behind still ends
    (600 s); no test waits on it.
    """

    def command(self, spec: ServiceSpec) -> list[str]:
        return [sys.executable, "-c", "import time; time.sleep(600)"]


@pytest.fixture
def sup() -> Iterator[Sleepers]:
    s = Sleepers(parse_stack(STACK))
    for c in s.children.values():
        c.status = Latest()
        s._spawn(c)
        c.state = "running"
    yield s
    s.shutdown()


def row(sup: Supervisor, name: str) -> dict[str, Any]:
    return next(r for r in sup.describe() if r["name"] == name)


def status(name: str, sent: int) -> ServiceStatus:
    return ServiceStatus(
        service=name, state="running", rate_hz=10.0, counters={"sent": sent}, wall_time=time.time()
    )


def test_a_killed_service_is_shown_as_its_policy_left_it(sup: Sleepers) -> None:
    sup.kill("cbf")
    r = row(sup, "cbf")
    assert (r["state"], r["pid"], r["exit_code"], r["restarts"]) == ("backoff", None, -9, 0)
    sup.kill("ping")  # restart = "never"
    r = row(sup, "ping")
    assert (r["state"], r["pid"], r["exit_code"]) == ("failed", None, -9)


def test_a_restarted_service_shows_no_status_of_its_previous_process(sup: Sleepers) -> None:
    box = sup.children["cbf"].status
    assert box is not None
    box.put(status("cbf", 41))
    before = row(sup, "cbf")
    assert before["last_status"]["counters"] == {"sent": 41}
    sup.restart("cbf")
    after = row(sup, "cbf")
    assert after["pid"] not in (None, before["pid"]) and after["restarts"] == 1
    assert after["last_status"] is None
    box.put(status("cbf", 2))  # the new process's first heartbeat
    assert row(sup, "cbf")["last_status"]["counters"] == {"sent": 2}


def test_a_status_says_how_old_it_is(sup: Sleepers) -> None:
    child = sup.children["cbf"]
    assert child.status is not None
    child.spawned_wall -= 60.0  # the process has run for a minute
    old = status("cbf", 5).model_copy(update={"wall_time": time.time() - 20.0})
    child.status.put(old)
    age = row(sup, "cbf")["last_status"]["age"]
    assert 20.0 <= age < 30.0  # stamped 20 s ago, read just now
