"""`semnav up` sends the scenario's goal at start (latched), `--no-goal` waits for a click."""

from __future__ import annotations

import threading
from collections.abc import Iterator

import pytest

from schemas.keys import GOAL
from schemas.messages import Goal
from services.bus import BusConfig, open_bus
from services.cli import build_parser
from services.foundation.scenario import load_scenario
from services.foundation.stack import ApiSpec, RouterSpec, Stack
from services.runner.up import scenario_goal_argv
from services.supervisor.__main__ import parse_goal
from services.supervisor.node import Supervisor
from tests.util import free_port, wait_for


def test_up_takes_the_goal_of_the_scenario_the_simulator_runs() -> None:
    corridor = load_scenario("corridor").goal  # the default stack's scenario
    argv = scenario_goal_argv("default", None, [])
    assert argv[0] == "--goal" and argv[2:] == ["--goal-tolerance", repr(corridor.tolerance)]
    assert [float(v) for v in argv[1].split(",")] == list(corridor.position)
    gap = load_scenario("narrow_gap").goal
    cases: list[tuple[str | None, list[str]]] = [
        ("narrow_gap", []),
        (None, ["simulator.scenario=narrow_gap"]),
    ]
    for scenario, overrides in cases:
        got = scenario_goal_argv("default", scenario, overrides)
        assert [float(v) for v in got[1].split(",")] == list(gap.position)
    with pytest.raises(SystemExit, match="no_such_scene"):
        scenario_goal_argv("default", "no_such_scene", [])
    assert build_parser().parse_args(["up", "--no-goal"]).no_goal
    assert not build_parser().parse_args(["up"]).no_goal


def test_goal_option_is_validated_with_its_name() -> None:
    assert parse_goal("1.5,-2", 0.3) == Goal(x=1.5, y=-2.0, tolerance=0.3)
    assert parse_goal("1,2,3.1", 0.2).theta == 3.1
    with pytest.raises(ValueError, match="--goal 'a,b'"):
        parse_goal("a,b", 0.2)
    with pytest.raises(ValueError, match="--goal '1'"):
        parse_goal("1", 0.2)
    with pytest.raises(ValueError, match="--goal-tolerance"):
        parse_goal("1,2", 0.0)


@pytest.fixture
def supervisor() -> Iterator[tuple[Supervisor, str]]:
    """A supervisor of no services started with a goal, in a thread; (it, its router)."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    stack = Stack(
        name="t", router=RouterSpec(listen=[endpoint]), api=ApiSpec(port=free_port()), services=[]
    )
    sup = Supervisor(stack, goal=Goal(x=6.0, y=0.5, tolerance=0.2))
    thread = threading.Thread(target=sup.run, daemon=True)
    thread.start()
    try:
        assert sup.ready.wait(30.0)
        yield sup, endpoint
    finally:
        sup.request_stop()
        thread.join(30.0)
    assert not thread.is_alive()


def test_the_supervisor_serves_the_start_goal_to_a_controller_that_comes_later(
    supervisor: tuple[Supervisor, str],
) -> None:
    _, endpoint = supervisor
    with open_bus("controller", BusConfig(connect=[endpoint])) as late:
        goal = wait_for(late.latest(GOAL).take, 10.0, "the start goal")
    assert (goal.x, goal.y, goal.tolerance, goal.source) == (6.0, 0.5, 0.2, "supervisor")


def test_the_supervisors_loop_withdraws_the_start_goal_a_click_superseded(
    supervisor: tuple[Supervisor, str],
) -> None:
    sup, endpoint = supervisor
    start = sup.start_goal
    assert start is not None and start.served
    with open_bus("dashboard", BusConfig(connect=[endpoint])) as cli:
        cli.publisher(GOAL).put(Goal(x=1.0, y=-1.0))
        wait_for(lambda: not start.served, 10.0, "the supervisor to withdraw the start goal")
    assert start.superseded_by is not None
    assert (start.superseded_by.x, start.superseded_by.source) == (1.0, "dashboard")
