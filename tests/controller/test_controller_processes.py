"""The controller as a real process: fed pose, grid and goal over zenoh by the test, it drives
a single integrator simulated here to the goal without entering h < 0, then stops it when
the poses stop."""

from __future__ import annotations

import numpy as np

from schemas.keys import CBF_GRID, CMD_VEL, GOAL, PLAN, POSE, status_topic
from schemas.messages import Goal, PoseEstimate, VelocityCommand
from services.bus import Bus
from tests.conftest import Procs
from tests.controller.test_controller_node import GOAL_XY, disk_grid, field_of
from tests.util import wait_for

DT = 0.2


def test_controller_process_drives_an_integrator_to_the_goal(
    router: str, test_bus: Bus, procs: Procs
) -> None:
    cmds = test_bus.queue(CMD_VEL, maxlen=10_000)
    plans = test_bus.queue(PLAN, maxlen=10_000)
    status = test_bus.latest(status_topic("controller"))
    pose_pub = test_bus.publisher(POSE)
    grid_pub = test_bus.publisher(CBF_GRID)
    goal_pub = test_bus.publisher(GOAL)
    view = test_bus.liveliness()
    # lockstep (the default) with frame_seq-matched grids, as the real pipeline runs
    procs.service("controller", router)
    wait_for(lambda: view.is_alive("controller"), 30.0, "the controller's liveliness token")

    field = field_of(disk_grid())
    goal = Goal(x=GOAL_XY[0], y=GOAL_XY[1], tolerance=0.1)
    x = np.zeros(3)

    def publish(n: int) -> None:
        grid_pub.put(disk_grid(n, DT * n))
        pose_pub.put(PoseEstimate(x=x[0], y=x[1], theta=x[2], frame_seq=n, stamp=DT * n))

    def first_command() -> VelocityCommand | None:
        # subscriptions propagate asynchronously: send goal, grid and pose until one drives
        goal_pub.put(goal)
        publish(0)
        return next((c for c in cmds.drain() if c.frame_seq == 0 and c.status == "ok"), None)

    cmd = wait_for(first_command, 20.0, "the first 'ok' command", interval=0.1)
    statuses: list[str] = []
    hs: list[float] = []
    ys: list[float] = []
    plan_frames: set[int] = set()
    n = 0
    while cmd.status != "goal_reached":
        assert n < 150, f"goal not reached in {n} steps; last status {cmd.status}"
        statuses.append(cmd.status)
        x = x + DT * np.array([cmd.vx, cmd.vy, cmd.omega])
        hs.append(float(field.value(x[None, :2])[0]))
        ys.append(abs(x[1]))
        n += 1
        publish(n)

        def command_for(k: int = n) -> VelocityCommand | None:
            plan_frames.update(p.frame_seq for p in plans.drain())
            return next((c for c in cmds.drain() if c.frame_seq == k), None)

        cmd = wait_for(command_for, 10.0, f"command for frame {n}")
        assert cmd.stamp == DT * n and cmd.pose_seq >= n and cmd.grid_seq >= n

    assert np.hypot(x[0] - GOAL_XY[0], x[1] - GOAL_XY[1]) <= goal.tolerance
    assert min(hs) >= 0.0  # never into the unsafe set
    assert min(hs) < 1.0 and max(ys) >= 0.5  # went round the disk on the straight line
    assert set(statuses) <= {"ok", "slack"}

    def all_plans() -> bool:  # a Plan for every solved step
        plan_frames.update(p.frame_seq for p in plans.drain())
        return set(range(n)) <= plan_frames

    wait_for(all_plans, 10.0, "a Plan for each of the frames 0..n-1")

    # the poses stop: zero velocity with 'stale_input' for the last frame, on a timer
    stale = wait_for(
        lambda: next((c for c in cmds.drain() if c.status == "stale_input"), None),
        10.0,
        "stale_input after the poses stop",
    )
    assert (stale.vx, stale.vy, stale.omega, stale.frame_seq) == (0.0, 0.0, 0.0, n)

    def counters() -> dict[str, int] | None:
        s = status.take()
        return s.counters if s is not None and s.counters.get("status.stale_input") else None

    c = wait_for(counters, 10.0, "ServiceStatus counting the stale stop")
    assert c["status.ok"] + c.get("status.slack", 0) >= len(statuses)
    assert c["status.goal_reached"] >= 1 and c["solve_us_last"] > 0
    assert c.get("errors", 0) == 0
