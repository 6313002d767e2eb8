"""A run's stack under the supervisor, started and observed by a test.

Tests that need the whole loop running while they do something to it (inject bad
input, move a service to another network namespace, open the dashboard in a browser)
start the stack file that ``semnav run`` would write, on free loopback ports, and talk
to it through an observer bus and the supervisor's HTTP API.
"""

from __future__ import annotations

import signal
import subprocess
import tomllib
from collections.abc import Callable
from pathlib import Path
from typing import Any

import httpx

from schemas.keys import GOAL, SIM_CONTROL, status_topic
from schemas.messages import Goal
from services.bus import BusConfig, open_bus
from services.foundation.registry import PIPELINE
from services.foundation.scenario import load_scenario
from services.runner.config import RunSettings
from services.runner.stack import available_services, stack_toml
from tests.conftest import Procs
from tests.util import free_port, stack_ready, wait_for


class StackUnderTest:
    """The run's stack file under a supervisor, with an observer bus on its router.

    ``available`` limits the services the supervisor starts (others may be started by
    the test itself); ``extra_listen`` adds router endpoints to the loopback one;
    ``patch`` may edit the stack file's text before it is started.
    """

    def __init__(
        self,
        out: Path,
        procs: Procs,
        settings: RunSettings,
        available: set[str] | None = None,
        extra_listen: tuple[str, ...] = (),
        patch: Callable[[str], str] | None = None,
        observer: str = "observer",
    ) -> None:
        self.out = out
        self.settings = settings
        self.scenario = load_scenario(settings.scenario)
        router_port, api_port = free_port(), free_port()
        self.endpoint = f"tcp/127.0.0.1:{router_port}"
        self.api = f"http://127.0.0.1:{api_port}"
        names = available_services() if available is None else available
        text = stack_toml(settings, self.scenario, out, router_port, api_port, names)
        if extra_listen:
            listen = ", ".join(f'"{ep}"' for ep in (self.endpoint, *extra_listen))
            text = text.replace(f'listen = ["{self.endpoint}"]', f"listen = [{listen}]")
        if patch is not None:
            text = patch(text)
        out.mkdir(parents=True, exist_ok=True)
        (out / "stack.toml").write_text(text)
        self.log = (out / "stack.log").open("wb")
        self.sup = procs.supervisor(out / "stack.toml", stdout=self.log, stderr=self.log)
        wait_for(lambda: stack_ready(self.api), 120.0, "the stack to come up", 0.2)
        self.bus = open_bus(observer, BusConfig(connect=[self.endpoint]))
        # the loop's services (some may be started by the test itself), plus what the
        # stack file starts besides them
        started = [svc["name"] for svc in tomllib.loads(text)["services"]]
        self.statuses = {
            s: self.bus.latest(status_topic(s))
            for s in dict.fromkeys((*PIPELINE, *started, "supervisor"))
        }
        self.goal = self.bus.publisher(GOAL)
        self.control = self.bus.publisher(SIM_CONTROL)

    def services(self) -> list[dict[str, Any]]:
        """The supervisor's GET /services."""
        rows: list[dict[str, Any]] = httpx.get(self.api + "/services", timeout=5.0).json()
        return rows

    def counter(self, service: str, name: str) -> int:
        """A counter from the service's newest status (-1 before its first status)."""
        st = self.statuses[service].peek()
        return -1 if st is None else st.counters.get(name, 0)

    def scenario_goal(self) -> Goal:
        g = self.scenario.goal
        return Goal(x=g.position[0], y=g.position[1], theta=g.heading, tolerance=g.tolerance)

    def send_goal(self) -> None:
        """Send the scenario's goal until the controller has received it."""
        goal = self.scenario_goal()

        def controller_has_goal() -> bool:
            self.goal.put(goal)
            return self.counter("controller", "received.goal") > 0

        wait_for(controller_has_goal, 30.0, "the controller to receive the goal", 0.2)

    def close(self) -> None:
        """Close the observer and stop the stack (SIGTERM: services stop in order)."""
        self.bus.close()
        if self.sup.poll() is None:
            self.sup.send_signal(signal.SIGTERM)
            try:
                self.sup.wait(timeout=60)
            except subprocess.TimeoutExpired:
                self.sup.kill()
                self.sup.wait()
        self.log.close()
