"""The supervisor starts services together unless depends_on orders them (no processes:
spawning and liveliness are stood in for)."""

from __future__ import annotations

import time
from typing import Any

from services.foundation.stack import parse_stack
from services.supervisor.child import Child
from services.supervisor.node import Supervisor

STACK = """
name = "t"
[[services]]
name = "a"
[[services]]
name = "b"
depends_on = ["a"]
[[services]]
name = "c"
[[services]]
name = "d"
depends_on = ["b", "c"]
ready_timeout = 5.0
[[services]]
name = "e"
depends_on = ["never"]
[[services]]
name = "never"
ready_timeout = 0.05
"""


class FakeProc:
    pid = 1

    def poll(self) -> int | None:
        return None


class Harness(Supervisor):
    """Each service gets its token two polls after its spawn, except 'never'."""

    def __init__(self) -> None:
        super().__init__(parse_stack(STACK))
        self.polls = 0
        self.spawned: dict[str, int] = {}
        self.ready_at: dict[str, int] = {}

    def _spawn(self, c: Child) -> None:
        c.proc = FakeProc()  # type: ignore[assignment]
        c.state = "starting"
        self.spawned[c.spec.name] = self.polls

    def _is_alive(self, name: str) -> bool:
        alive = name != "never" and name in self.spawned and self.polls - self.spawned[name] >= 2
        if alive:
            self.ready_at.setdefault(name, self.polls)
        return alive

    def _poll_events(self, timeout: float) -> None:
        self.polls += 1
        time.sleep(min(timeout, 0.01))


def test_independent_services_start_together_and_dependents_wait() -> None:
    h = Harness()
    h._start_all()
    s, r = h.spawned, h.ready_at
    assert s["a"] == s["c"] == s["never"] == 0  # no dependencies: all in the first pass
    assert s["b"] >= r["a"] > 0  # b waits for a's token
    assert s["d"] >= max(r["b"], r["c"])  # d waits for both
    assert "never" not in r and "e" in s  # a service that never gets ready is given up on
    assert all(h.children[n].state == "running" for n in "abcde")


def test_stop_order_stays_the_reverse_of_the_dependency_order() -> None:
    h = Harness()
    stopped: list[str] = []

    def terminate(c: Child) -> None:
        stopped.append(c.spec.name)

    h._terminate = terminate  # type: ignore[method-assign]
    h.shutdown()
    order = [s.name for s in h.stack.start_order()]
    assert stopped == order[::-1]
    pos: dict[str, Any] = {n: i for i, n in enumerate(stopped)}
    assert pos["d"] < pos["b"] < pos["a"] and pos["e"] < pos["never"]
