"""Path following and progress: the pure helpers, the MPC's path reference, and the node's
use of Path/1 (lockstep wait, goal fallback, stuck)."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import pytest

from schemas.keys import PATH
from schemas.messages import Path
from services.controller.config import ControllerSettings
from services.controller.mpc import MpcCbf
from services.controller.path import PathGeometry, PathTracker, ProgressMonitor
from tests.controller.test_controller_node import GOAL_XY as GOAL
from tests.controller.test_controller_node import Harness
from tests.util import wait_for


def test_projection_and_points_along_a_polyline() -> None:
    g = PathGeometry.of([[0.0, 0.0], [2.0, 0.0], [2.0, 2.0]])
    assert g.length == 4.0
    assert g.project([1.0, 0.3]) == pytest.approx(1.0)
    assert g.project([2.4, 1.5]) == pytest.approx(3.5)
    np.testing.assert_allclose(g.at([0.5, 2.5, 9.0]), [[0.5, 0.0], [2.0, 0.5], [2.0, 2.0]])


def test_tracker_does_not_jump_to_a_far_part_of_a_path_that_comes_back() -> None:
    # a hairpin: out along y = 0, back along y = 0.4
    g = PathGeometry.of([[0.0, 0.0], [5.0, 0.0], [5.0, 0.4], [0.0, 0.4]])
    t = PathTracker(g)
    assert t.update([1.0, 0.1], reach=2.0) == pytest.approx(1.0)
    # next step the robot is nearer the return leg, but the tracker stays on the outbound one
    assert t.update([1.2, 0.25], reach=2.0) == pytest.approx(1.2)
    ref = t.reference(1.2, 0.1, 20)
    assert ref.shape == (21, 2) and np.allclose(ref[:, 1], 0.0)
    assert ref[-1, 0] == pytest.approx(3.2)


def test_progress_monitor_says_stuck_after_stuck_time_without_progress() -> None:
    m = ProgressMonitor(stuck_time=2.0, stuck_progress=0.1)
    assert not m.update(0.0, 5.0)
    assert not m.update(1.0, 4.95)  # less than stuck_progress: no progress yet
    assert not m.update(1.9, 4.95)
    assert m.update(2.0, 4.92)
    assert not m.update(2.2, 4.85)  # progress restarts the count
    assert not m.update(4.1, 4.85)
    assert m.update(4.2, 4.85)


def test_mpc_follows_the_path_reference_not_the_goal(linear_barrier: Callable[..., Any]) -> None:
    s = ControllerSettings()
    barrier = linear_barrier((0.0, 0.0), 1.8)  # no obstacle
    goal = np.array([3.0, 0.0])
    path = PathTracker(PathGeometry.of([[0, 0], [0, 2], [3, 2], [3, 0]]))
    x = np.zeros(3)
    s0 = path.update(x[:2], 2.0)
    ref = path.reference(s0, s.path_speed * s.dt, s.horizon)
    toward_goal = MpcCbf(s).step(x, goal, barrier)
    along_path = MpcCbf(s).step(x, goal, barrier, ref)
    assert toward_goal.u[0] > 0.4 and abs(toward_goal.u[1]) < 0.05
    assert along_path.u[1] > 0.4 and abs(along_path.u[0]) < 0.05
    with pytest.raises(ValueError, match="reference"):
        MpcCbf(s).step(x, goal, barrier, ref[:5])


def up_first(n: int, goal: tuple[float, float] = GOAL) -> Path:
    """A path from the origin that goes up (+y) before it turns to the goal."""
    return Path(
        status="ok",
        goal=list(goal),
        waypoints=np.array([[0.0, 0.0], [0.0, 1.2], [goal[0], 1.2], list(goal)]),
        length=2.4 + goal[0],
        cost=5.0,
        library_seq=0,
        planned_stamp=0.2 * n,
        reason="first",
        frame_seq=n,
        stamp=0.2 * n,
    )


def test_node_follows_a_fresh_path_and_falls_back_to_the_goal_without_one() -> None:
    with Harness(["grid_wait=5.0", "path_wait=0.3", "pose_timeout=30.0"]) as h:
        path_pub = h.peer("test").publisher(PATH)
        h.goal()
        h.grid(1)
        path_pub.put(up_first(1))
        h.pose(1)
        cmd = h.command(1)
        assert cmd.status == "ok" and cmd.vy > 0.3 and abs(cmd.vx) < 0.15
        assert h.counter("reference.path") == 1 and h.counter("following_path") == 1
        # frame 2: the grid comes, the path does not (planner down): after path_wait the
        # command goes toward the goal, and says so
        h.grid(2)
        h.pose(2)
        cmd = h.command(2)
        assert cmd.status == "ok" and cmd.vx > 0.2
        assert h.counter("path_wait_timeouts") == 1 and h.counter("reference.goal") == 1
        assert h.counter("following_path") == 0
        # frame 3: the planner counts as down, no second wait
        h.grid(3)
        h.pose(3)
        h.command(3)
        assert h.counter("path_wait_timeouts") == 1 and h.counter("reference.goal") == 2
        # a path again (for another goal: not followed), then one for this goal
        path_pub.put(up_first(4, goal=(3.0, 1.0)))
        h.grid(4)
        h.pose(4)
        toward_goal = h.command(4)
        assert h.counter("reference.goal") == 3
        path_pub.put(up_first(5))
        h.grid(5)
        h.pose(5)
        # warm start from frame 4's plan, which turned down (-y) round the disk (frame 3's
        # hard QP about the plan into the disk failed: replanned from standstill): the path
        # that goes up (+y) turns the command up from there
        assert h.command(5).vy > toward_goal.vy + 0.1 and h.counter("reference.path") == 2


def test_node_says_stuck_when_the_robot_makes_no_progress() -> None:
    # pose_timeout: a slow test thread must not make a stale-pose stop (which restarts the
    # progress count)
    with Harness(["grid_wait=5.0", "path_wait=0.2", "stuck_time=1.0", "pose_timeout=30.0"]) as h:
        h.goal()
        statuses = []
        for n in range(1, 9):  # the pose never moves: 0.2 s of sim time per frame
            h.grid(n)
            h.pose(n)
            statuses.append(h.command(n).status)
        assert statuses[:5] == ["ok"] * 5  # t = 0.2 .. 1.0: less than stuck_time since 0.2
        assert statuses[5:] == ["stuck"] * 3
        wait_for(lambda: h.counter("status.stuck") == 3, 5.0, "stuck counted")


def test_realtime_follows_the_newest_path_until_it_is_older_than_path_timeout() -> None:
    with Harness(["clock=realtime", "path_timeout=1.0"]) as h:
        path_pub = h.peer("test").publisher(PATH)
        h.goal()
        h.grid(1)
        path_pub.put(up_first(1))
        wait_for(lambda: h.node.following.path is not None, 5.0, "path taken")
        h.pose(1)
        assert h.command(1).vy > 0.3 and h.counter("reference.path") == 1
        h.grid(8)
        h.pose(8)  # 1.4 s of sim time after the path's stamp: too old to follow
        h.command(8)
        assert h.counter("reference.goal") == 1 and h.counter("path_wait_timeouts") == 0


def test_poses_that_keep_coming_do_not_restart_the_wait_for_a_missing_path() -> None:
    # the planner is down; the same frame's grid and pose arrive again and again (as a
    # sender retrying does): the path wait runs from the first, and the pose is answered
    with Harness(["grid_wait=5.0", "path_wait=0.5", "pose_timeout=30.0"]) as h:
        h.goal()

        def resend() -> bool:
            h.grid(0)
            h.pose(0)
            return h.counter("path_wait_timeouts") >= 1

        wait_for(resend, 10.0, "the path wait to time out", interval=0.05)
        cmd = h.command(0)
        assert cmd.status == "ok" and h.counter("reference.goal") >= 1
        assert h.counter("poses_superseded") >= 1
