"""`semnav up` sends the scenario's goal at start (latched), `--no-goal` waits for a click."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import threading
from collections.abc import Iterator
from pathlib import Path

import pytest

from schemas.keys import GOAL
from schemas.messages import Goal
from services.bus import BusConfig, open_bus
from services.cli import build_parser
from services.foundation.scenario import load_scenario
from services.foundation.stack import COMPOSE_DIR, ApiSpec, RouterSpec, Stack
from services.runner.stack import map_identity
from services.runner.up import UpError, plan_up
from services.supervisor.__main__ import parse_goal
from services.supervisor.node import Supervisor
from tests.conftest import Procs
from tests.util import free_port, stack_ready, wait_for


def test_up_takes_the_goal_of_the_scenario_the_simulator_runs() -> None:
    corridor = load_scenario("corridor").goal  # the default stack's scenario
    goal = plan_up("default").goal
    assert goal is not None and (goal.x, goal.y) == tuple(corridor.position)
    assert goal.tolerance == corridor.tolerance and goal.theta == corridor.heading
    gap = load_scenario("narrow_gap").goal
    for got in (
        plan_up("default", scenario="narrow_gap").goal,
        plan_up("default", sets=["simulator.scenario=narrow_gap"]).goal,
        plan_up("default", scenario="narrow_gap", sets=["simulator.scenario=narrow_gap"]).goal,
    ):
        assert got is not None and (got.x, got.y) == tuple(gap.position)
    with pytest.raises(UpError, match="no_such_scene"):
        plan_up("default", scenario="no_such_scene")
    with pytest.raises(
        UpError, match=re.escape("'narrow_gap' and --set simulator.scenario='corridor'")
    ):
        plan_up("default", scenario="narrow_gap", sets=["simulator.scenario=corridor"])
    assert plan_up("default", send_goal=False).goal is None
    assert build_parser().parse_args(["up", "--no-goal"]).no_goal
    assert not build_parser().parse_args(["up"]).no_goal


def test_up_reads_a_stack_files_scenario_beside_it(tmp_path: Path) -> None:
    """A stack file's relative scenario is the file beside it, for the goal as for the
    simulator (the goal was read from the working directory's, or not found)."""
    lab = tmp_path / "lab"
    lab.mkdir()
    text = (COMPOSE_DIR / "default.toml").read_text()
    assert 'scenario = "corridor"' in text
    (lab / "stack.toml").write_text(text.replace('"corridor"', '"my_scene.toml"'))
    scene = (COMPOSE_DIR / "scenarios" / "narrow_gap.toml").read_text()
    assert "position = [6.0, 0.0]" in scene
    (lab / "my_scene.toml").write_text(scene.replace("[6.0, 0.0]", "[5.5, 0.25]"))
    plan = plan_up(str(lab / "stack.toml"))
    assert plan.goal is not None and (plan.goal.x, plan.goal.y) == (5.5, 0.25)
    sim = plan.stack.service("simulator").set
    assert sim["scenario"] == str((lab / "my_scene.toml").resolve())


def test_semnav_up_runs_the_stack_it_planned_and_sends_its_goal(
    tmp_path: Path, procs: Procs
) -> None:
    """End to end: ``semnav up`` on a stack file whose scenario is the file beside it sends
    that scenario's goal, its simulator runs that scenario, and Ctrl-C stops it with 0."""
    router, api_port = f"tcp/127.0.0.1:{free_port()}", free_port()
    stack = tmp_path / "stack.toml"
    stack.write_text(
        f'name = "lab"\n[router]\nlisten = ["{router}"]\n[api]\nport = {free_port()}\n'
        '[[services]]\nname = "simulator"\nrestart = "never"\n'
        'set = { scenario = "my_scene.toml", clock = "lockstep", '
        '"camera.width" = 64, "camera.height" = 48 }\n'
    )
    scene = (COMPOSE_DIR / "scenarios" / "narrow_gap.toml").read_text()
    assert 'name = "narrow_gap"' in scene
    mine = scene.replace("[6.0, 0.0]", "[5.5, 0.25]").replace('"narrow_gap"', '"my_scene"')
    (tmp_path / "my_scene.toml").write_text(mine)
    log = tmp_path / "up.log"
    with log.open("wb") as out:
        up = procs.start(
            "-m", "services.cli", "up", "--stack", str(stack), "--api-port", str(api_port),
            stdout=out, stderr=subprocess.STDOUT, cwd=str(COMPOSE_DIR.parent / "docs"),
        )  # fmt: skip
    api = f"http://127.0.0.1:{api_port}"
    wait_for(lambda: stack_ready(api) or up.poll() is not None, 60.0, "the stack")
    assert up.poll() is None, log.read_text()
    with open_bus("test", BusConfig(connect=[router])) as bus:
        goal = wait_for(bus.latest(GOAL).take, 10.0, "the start goal")
    assert (goal.x, goal.y, goal.source) == (5.5, 0.25, "supervisor")
    wait_for(lambda: "scenario my_scene" in log.read_text(), 30.0, "the simulator's start line")
    os.kill(up.pid, signal.SIGINT)
    assert up.wait(timeout=30.0) == 0, log.read_text()
    assert "semnav: stack 'lab' (simulator)" in log.read_text()


def test_up_takes_the_goal_of_a_scenario_with_a_class_of_the_users(tmp_path: Path) -> None:
    classes = tmp_path / "classes.toml"
    classes.write_text('[classes.sofa]\nstationarity = "static"\ncolor = [0.5, 0.3, 0.2]\n')
    scene = (COMPOSE_DIR / "scenarios" / "narrow_gap.toml").read_text()
    assert '"drawer_static"' in scene
    path = tmp_path / "sofa.toml"
    path.write_text(scene.replace('"drawer_static"', '"sofa"'))
    with pytest.raises(UpError, match="unknown object class 'sofa'"):
        plan_up("default", scenario=str(path))
    plan = plan_up("default", scenario=str(path), classes=str(classes))
    assert plan.goal is not None and (plan.goal.x, plan.goal.y) == (6.0, 0.0)
    assert plan.stack.service("perception").set["classes"] == str(classes.resolve())
    mapper = plan.stack.service("mapper").set["scenario"]
    assert plan.scenario is not None and mapper == map_identity(plan.scenario)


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
