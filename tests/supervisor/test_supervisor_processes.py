"""The supervisor as a real process: start order, restart by policy, fault hooks, clean stop."""

from __future__ import annotations

import os
import signal
import subprocess
from pathlib import Path
from typing import Any

import httpx
import pytest

from schemas.keys import RESET
from schemas.messages import Reset
from services.bus import BusConfig, open_bus
from tests.conftest import Procs
from tests.util import free_port, ping_stack, stack_ready, wait_for

STACK = """
name = "test"
preload = {preload}
[router]
listen = ["tcp/127.0.0.1:{router}"]
[api]
port = {api}
[defaults]
backoff_initial = 0.2
[[services]]
name = "simulator"
restart = "on-failure"
set = {{ scenario = "corridor", clock = "realtime", "camera.width" = 64, "camera.height" = 48 }}
[[services]]
name = "ping"
module = "services.ping"
restart = "never"
depends_on = ["simulator"]
"""


def pid_gone(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    # a zombie still answers kill(0); look at its state
    try:
        return Path(f"/proc/{pid}/stat").read_text().split()[2] == "Z"
    except FileNotFoundError:
        return True


class Api:
    def __init__(self, port: int) -> None:
        self.base = f"http://127.0.0.1:{port}"

    def get(self, path: str) -> Any:
        return httpx.get(self.base + path, timeout=5.0).json()

    def post(self, path: str) -> httpx.Response:
        return httpx.post(self.base + path, timeout=10.0)

    def ready(self) -> bool:
        return stack_ready(self.base)

    def service(self, name: str) -> dict[str, Any]:
        row: dict[str, Any] = self.get(f"/services/{name}")
        return row


@pytest.fixture(params=[True, False], ids=["forked", "spawned"])
def stack(request: pytest.FixtureRequest, tmp_path: Path, procs: Procs) -> tuple[Any, Api]:
    """The stack, its services forked from the fork server or spawned with ``python -m``."""
    api_port = free_port()
    path = tmp_path / "stack.toml"
    preload = "true" if request.param else "false"
    path.write_text(STACK.format(router=free_port(), api=api_port, preload=preload))
    sup = procs.supervisor(path)
    api = Api(api_port)
    wait_for(api.ready, 60.0, "the stack to come up")
    return sup, api


def test_supervisor_restarts_by_policy_and_stops_cleanly(stack: tuple[Any, Api]) -> None:
    sup, api = stack
    rows = {r["name"]: r for r in api.get("/services")}
    assert rows["simulator"]["state"] == "running" and rows["simulator"]["alive"]
    assert rows["ping"]["state"] == "running" and rows["ping"]["alive"]
    first_pid = rows["simulator"]["pid"]

    # SIGKILL the simulator: on-failure restarts it with a new pid and a new token
    assert api.post("/services/simulator/kill").status_code == 200
    row = wait_for(
        lambda: (
            (r := api.service("simulator"))["restarts"] == 1
            and r["state"] == "running"
            and r["alive"]
            and r
        ),
        30.0,
        "simulator restart",
    )
    assert row["pid"] != first_pid and pid_gone(first_pid)

    # freeze for a bounded time: frozen now, running again by itself afterwards
    assert api.post("/services/simulator/freeze?seconds=1").json()["state"] == "frozen"
    wait_for(lambda: api.service("simulator")["state"] == "running", 15.0, "timed resume")

    # SIGKILL a restart="never" service: it stays down
    ping_pid = api.service("ping")["pid"]
    api.post("/services/ping/kill")
    wait_for(lambda: api.service("ping")["state"] == "failed", 10.0, "ping marked failed")
    assert api.service("ping")["restarts"] == 0 and pid_gone(ping_pid)
    assert api.post("/services/ping/kill").status_code == 409
    assert api.post("/services/nobody/kill").status_code == 404

    # SIGTERM: everything stops, nothing is left behind
    children = [r["pid"] for r in api.get("/services") if r["pid"]]
    sup.send_signal(signal.SIGTERM)
    assert sup.wait(timeout=30) == 0
    assert all(pid_gone(p) for p in children)


def test_children_stop_when_the_supervisor_is_killed(stack: tuple[Any, Api]) -> None:
    sup, api = stack
    children = [r["pid"] for r in api.get("/services") if r["pid"]]
    assert len(children) == 2
    os.kill(sup.pid, signal.SIGKILL)
    sup.wait()
    wait_for(lambda: all(pid_gone(p) for p in children), 20.0, "orphans to stop by themselves")


def _supervise(tmp_path: Path, procs: Procs, args: str) -> tuple[Any, Path]:
    """The supervisor on a ping stack, ping started with ``args`` (TOML list items) and
    waited for up to 60 s; its output goes to the returned log."""
    path = tmp_path / "stack.toml"
    ping_stack(path, ping=f"args = [{args}]\nready_timeout = 60.0\n")
    log = tmp_path / "supervisor.log"
    with log.open("wb") as out:
        sup = procs.start(
            "-m", "services.supervisor", "--stack", str(path), stdout=out, stderr=subprocess.STDOUT
        )
    return sup, log


def test_ctrl_c_during_start_up_is_reported_as_an_interrupted_start_up(
    tmp_path: Path, procs: Procs
) -> None:
    # ping's ready token goes to another namespace: the supervisor waits until ready_timeout
    sup, log = _supervise(tmp_path, procs, '"--namespace", "elsewhere"')
    wait_for(lambda: "started ping" in log.read_text(), 30.0, "the supervisor to start ping")
    os.kill(sup.pid, signal.SIGINT)
    assert sup.wait(timeout=30.0) == 0
    text = log.read_text()
    assert "start-up interrupted (stop requested) while waiting" in text
    assert "for ping to become ready" in text
    assert "did not become ready" not in text
    assert "stopped ping" in text


def test_a_service_that_dies_during_start_up_is_reported_as_exited(
    tmp_path: Path, procs: Procs
) -> None:
    sup, log = _supervise(tmp_path, procs, '"--no-such-option"')
    wait_for(lambda: "stack 'test' up" in log.read_text(), 30.0, "the start-up to end")
    text = log.read_text()
    assert "ping exited (2)" in text and "before it became ready" in text
    assert "did not become ready" not in text
    os.kill(sup.pid, signal.SIGINT)
    assert sup.wait(timeout=30.0) == 0


def test_a_service_started_again_after_a_reset_starts_as_of_it(stack: tuple[Any, Api]) -> None:
    _, api = stack
    health = api.get("/health")
    bus = open_bus("test", BusConfig(connect=health["router"], namespace=health["namespace"]))
    try:
        bus.publisher(RESET).put(
            Reset(run_id="ep-1", settings={"simulator": {"scenario": "narrow_gap"}})
        )

        def run_of(name: str) -> str | None:
            st = api.service(name)["last_status"]
            return None if st is None else st["run_id"]

        wait_for(lambda: run_of("simulator") == "ep-1", 30.0, "the simulator's reset")
        wait_for(lambda: run_of("ping") == "ep-1", 30.0, "ping's reset")
        # a crash: the restart policy starts it again, in the episode, not the stack's
        first = api.service("simulator")["pid"]
        assert api.post("/services/simulator/kill").status_code == 200
        wait_for(
            lambda: (
                (r := api.service("simulator"))["pid"] not in (None, first)
                and r["last_status"] is not None
            ),
            30.0,
            "the new simulator's first status",
        )
        assert run_of("simulator") == "ep-1"
        # and so does a restart asked for
        assert api.post("/services/ping/restart").status_code == 200
        wait_for(lambda: api.service("ping")["last_status"] is not None, 30.0, "ping's status")
        assert run_of("ping") == "ep-1"
    finally:
        bus.close()
