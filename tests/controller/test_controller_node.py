"""The controller's bus shell on a fake bus: one command per pose, lockstep grid matching,
fail-safe stops, live settings, exceptions."""

from __future__ import annotations

import time
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest

from schemas.keys import CBF_GRID, CMD_VEL, GOAL, PLAN, POSE
from schemas.messages import (
    CbfGrid,
    CbfParams,
    CommandStatus,
    Goal,
    PoseEstimate,
    VelocityCommand,
)
from services.controller.config import ControllerSettings
from services.controller.node import ControllerNode
from services.foundation.grid_field import GridField
from services.runtime import SettingsError, build_settings, updated_settings
from tests.node_harness import NodeHarness
from tests.util import wait_for

CENTRE = (1.5, 0.05)
RADIUS = 0.3
GOAL_XY = (3.0, 0.0)
PARAMS = CbfParams(theta_z=0.6, theta_zero=0.15, cutoff=1.8, bias=0.75, lambda_c=3.0, lambda_s=2.0)


def disk_h(xy: np.ndarray) -> np.ndarray:
    """The analytic barrier the grids sample: min(3 (|p - c| - r) - 0.75, 1.8)."""
    d = np.linalg.norm(xy - np.asarray(CENTRE), axis=-1)
    h: np.ndarray = np.minimum(3.0 * (d - RADIUS) - 0.75, 1.8)
    return h


def disk_grid(frame_seq: int = -1, stamp: float = 0.0, resolution: float = 0.05) -> CbfGrid:
    """A 5 cm CbfGrid of `disk_h` over x in [-1, 4], y in [-1.5, 1.5]."""
    origin = np.array([-1.0, -1.5])
    nx, ny = round(5.0 / resolution) + 1, round(3.0 / resolution) + 1
    ix, iy = np.meshgrid(np.arange(nx), np.arange(ny))
    xy = origin + resolution * np.stack([ix, iy], axis=-1)
    h = disk_h(xy).astype(np.float32)
    return CbfGrid(
        origin=origin.tolist(),
        resolution=resolution,
        h=h,
        object_id=np.zeros(h.shape, np.int32),
        mode="semantic",
        params=PARAMS,
        library_seq=0,
        frame_seq=frame_seq,
        stamp=stamp,
        library_stamp=stamp,
        library_frame_seq=frame_seq,
    )


def field_of(grid: CbfGrid) -> GridField:
    return GridField(grid.origin, grid.resolution, grid.h)


class Harness(NodeHarness[ControllerNode]):
    """A controller node on the fake hub, and the test's side of the wire (peer "test")."""

    def __init__(self, overrides: list[str]) -> None:
        settings = build_settings(ControllerSettings, None, overrides)
        super().__init__("controller", lambda bus: ControllerNode(bus, settings))
        self.cmds = self.peer("test").queue(CMD_VEL, maxlen=1000)
        self.plans = self.peer("test").queue(PLAN, maxlen=1000)

    def pose(
        self, n: int, x: float = 0.0, y: float = 0.0, theta: float = 0.0, stamp: float | None = None
    ) -> PoseEstimate:
        msg = PoseEstimate(
            x=x, y=y, theta=theta, frame_seq=n, stamp=0.2 * n if stamp is None else stamp
        )
        return self.publish("test", POSE, msg)

    def goal(self, x: float = GOAL_XY[0], y: float = GOAL_XY[1], **kw: Any) -> Goal:
        return self.publish("test", GOAL, Goal(x=x, y=y, **kw))

    def grid(self, n: int = -1, stamp: float | None = None) -> CbfGrid:
        return self.put_grid(disk_grid(n, 0.2 * max(n, 0) if stamp is None else stamp))

    def put_grid(self, grid: CbfGrid) -> CbfGrid:
        return self.publish("test", CBF_GRID, grid)

    def command(self, n: int | None = None, timeout: float = 10.0) -> VelocityCommand:
        """The next command (for frame n when given; others are skipped)."""

        def next_one() -> VelocityCommand | None:
            while (c := self.cmds.take()) is not None:
                if n is None or c.frame_seq == n:
                    return c
            return None

        return wait_for(next_one, timeout, f"command for frame {n}")

    def settings(self, **values: Any) -> None:
        self.update(values)

    def drive(self, frames: int) -> tuple[list[CommandStatus], np.ndarray]:
        """Close the loop from the origin for up to ``frames`` frames of 0.2 s: answer frame
        n with the disk grid and the pose the commands so far integrate to, until a
        command says goal_reached. Returns every command's status and the poses after
        each applied command, (N + 1, 3) [x, y, theta] from the start."""
        x = np.array([0.0, 0.0, 0.0])
        statuses, poses = [], [x]
        for n in range(frames):
            self.grid(n)
            self.pose(n, *x)
            cmd = self.command(n)
            statuses.append(cmd.status)
            if cmd.status == "goal_reached":
                break
            x = x + 0.2 * np.array([cmd.vx, cmd.vy, cmd.omega])
            poses.append(x)
        return statuses, np.array(poses)


@pytest.fixture
def lockstep() -> Iterator[Harness]:
    with Harness(["grid_wait=5.0"]) as h:
        yield h


@pytest.fixture
def realtime() -> Iterator[Harness]:
    with Harness(["clock=realtime"]) as h:
        yield h


def test_pose_grid_and_goal_give_a_command_for_that_frame_and_a_plan(lockstep: Harness) -> None:
    h = lockstep
    grid = h.grid(5)
    h.goal()
    pose = h.pose(5, x=0.0, y=0.0)
    cmd = h.command(5)
    assert cmd.status == "ok"
    assert (cmd.frame_seq, cmd.stamp, cmd.pose_seq, cmd.grid_seq) == (5, 1.0, pose.seq, grid.seq)
    assert cmd.source == "controller"
    assert 0.1 < cmd.vx <= 0.5 + 1e-9 and abs(cmd.vy) <= 0.5 + 1e-9  # towards the goal, boxed
    assert cmd.h == pytest.approx(float(field_of(grid).value(np.zeros((1, 2)))[0]), abs=1e-9)
    assert cmd.h == pytest.approx(float(disk_h(np.zeros(2))), abs=0.01)
    assert cmd.solve_ms > 0.0
    plan = wait_for(h.plans.take, 10.0, "plan")
    assert (plan.frame_seq, plan.stamp, plan.controller, plan.gamma, plan.dt) == (
        5,
        1.0,
        "cbf",
        0.1,
        0.2,
    )
    assert plan.states.shape == (21, 3) and plan.inputs.shape == (20, 3) and plan.h.shape == (21,)
    np.testing.assert_allclose(plan.states[0], [0.0, 0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(plan.inputs[0], [cmd.vx, cmd.vy, cmd.omega], atol=1e-12)
    np.testing.assert_allclose(plan.h, field_of(grid).value(plan.states[:, :2]), atol=1e-9)
    assert plan.h.min() >= 0.0
    assert h.counter("status.ok") == 1 and h.counter("plans") == 1
    assert h.counter("solve_us_last") == round(1e3 * cmd.solve_ms)


def test_lockstep_waits_for_the_grid_of_the_poses_frame(lockstep: Harness) -> None:
    h = lockstep
    h.grid(4)
    h.goal()
    h.pose(5)
    newer = h.grid(5)  # the grid derived from frame 5 arrives after the pose
    cmd = h.command(5)
    assert cmd.grid_seq == newer.seq and cmd.status == "ok"
    assert h.counter("grid_wait_timeouts") == 0


def test_a_newer_pose_supersedes_the_waiting_one(lockstep: Harness) -> None:
    h = lockstep
    h.grid(4)
    h.goal()
    h.pose(5)
    wait_for(lambda: h.node.waiting.pose is not None, 10.0, "pose 5 waiting for its grid")
    h.pose(6, x=0.1)
    wait_for(lambda: h.counter("poses_superseded") == 1, 10.0, "pose 6 superseding pose 5")
    grid = h.grid(6)
    seen: list[VelocityCommand] = []

    def command_6() -> VelocityCommand | None:
        seen.extend(h.cmds.drain())
        return next((c for c in seen if c.frame_seq == 6), None)

    cmd = wait_for(command_6, 10.0, "the command for pose 6")
    assert cmd.grid_seq == grid.seq
    # pose 5 got no command (a slow test thread may see stale-pose stops before any pose)
    assert all(c.frame_seq in (-1, 6) for c in seen), [c.frame_seq for c in seen]
    assert all(c.status == "stale_input" for c in seen if c.frame_seq == -1)


def test_lockstep_stops_when_the_frames_grid_does_not_come_within_grid_wait() -> None:
    """A killed or frozen mapper/CBF: the robot does not drive on the older grid."""
    with Harness(["grid_wait=0.2"]) as h:
        old = h.grid(4)
        h.goal()
        h.pose(5)
        cmd = h.command(5)
        assert (cmd.status, cmd.vx, cmd.vy, cmd.omega) == ("stale_input", 0.0, 0.0, 0.0)
        assert cmd.grid_seq == old.seq
        assert h.counter("grid_wait_timeouts") == 1
        fresh = h.grid(6)  # the pipeline is back: the next frame's grid comes, it drives
        h.pose(6)
        cmd = h.command(6)
        assert cmd.status == "ok" and cmd.grid_seq == fresh.seq and cmd.vx > 0.1
        assert h.counter("grid_wait_timeouts") == 1


def test_realtime_uses_the_newest_grid_at_once(realtime: Harness) -> None:
    h = realtime
    old = h.grid(4)
    h.goal()
    h.pose(5)
    cmd = h.command(5)
    assert cmd.grid_seq == old.seq and cmd.status == "ok"
    assert h.counter("grid_wait_timeouts") == 0


def test_no_goal_is_a_zero_command(lockstep: Harness) -> None:
    h = lockstep
    grid = h.grid(0)
    h.pose(0, x=0.5, y=-0.2)
    cmd = h.command(0)
    assert (cmd.status, cmd.vx, cmd.vy, cmd.omega, cmd.grid_seq) == ("no_goal", 0, 0, 0, grid.seq)
    assert cmd.h == pytest.approx(float(field_of(grid).value(np.array([[0.5, -0.2]]))[0]))
    assert len(h.plans) == 0 and h.counter("status.no_goal") == 1


def test_no_grid_is_a_zero_no_map_command(realtime: Harness) -> None:
    h = realtime
    h.goal()
    h.pose(0)
    cmd = h.command(0)
    assert (cmd.status, cmd.vx, cmd.vy, cmd.omega) == ("no_map", 0, 0, 0)
    assert cmd.h is None and cmd.grid_seq == -1
    # the map arrives: the next pose drives, no restart needed
    h.grid(1)
    h.pose(1)
    assert h.command(1).status == "ok"


def test_no_pose_stops_on_a_timer_until_a_pose_arrives() -> None:
    pose_timeout, dt, margin = 0.3, 0.2, 0.5
    with Harness(["clock=realtime", f"pose_timeout={pose_timeout}", f"dt={dt}"]) as h:
        first = h.command(timeout=10.0)  # before any pose: stale, frame_seq -1
        assert (first.status, first.frame_seq, first.pose_seq, first.h) == (
            "stale_input",
            -1,
            -1,
            None,
        )
        h.grid(0)
        h.goal()
        for n in range(3):
            t_last = time.time()  # just before the last pose
            h.pose(n, x=0.1 * n)
            assert h.command(n).status == "ok"
        stale = h.command(timeout=10.0)
        assert stale.status == "stale_input" and stale.frame_seq == 2
        assert (stale.vx, stale.vy, stale.omega) == (0.0, 0.0, 0.0)
        assert stale.h == pytest.approx(float(disk_h(np.array([0.2, 0.0]))), abs=0.01)
        assert pose_timeout - 0.01 <= stale.wall_time - t_last <= pose_timeout + dt + margin
        again = h.command(timeout=10.0)  # repeated every control period
        assert again.status == "stale_input" and again.frame_seq == 2
        assert 0.5 * dt <= again.wall_time - stale.wall_time <= dt + margin
        h.pose(3, x=0.3)
        back = h.command(3)
        assert back.status == "ok" and back.vx > 0.0
        assert h.counter("status.stale_input") >= 3


def test_a_slow_lockstep_step_does_not_change_the_next_command() -> None:
    """In lockstep a pause longer than pose_timeout (a slow step under load) publishes
    stale_input stops, but the next pose gets exactly the command it gets without the
    pause: the run depends on its seed, not on wall time."""

    def run(pause: bool) -> list[tuple[float, float, float]]:
        with Harness(["grid_wait=5.0", "pose_timeout=0.2"]) as h:
            h.goal()
            out = []
            for n in range(4):
                h.grid(n)
                h.pose(n, x=0.5 + 0.1 * n, y=0.02 * n, theta=0.05 * n)  # near the disk
                c = h.command(n)
                out.append((c.vx, c.vy, c.omega))
                if pause and n == 1:
                    wait_for(
                        lambda: next(
                            (c for c in h.cmds.drain() if c.status == "stale_input"), None
                        ),
                        10.0,
                        "the pose-timeout stop",
                    )
            return out

    paused, straight = run(pause=True), run(pause=False)
    for a, b in zip(paused, straight, strict=True):
        assert a == pytest.approx(b, abs=1e-9)


def test_grid_too_old_in_sim_time_is_stale(lockstep: Harness) -> None:
    h = lockstep
    h.grid(100, stamp=0.0)  # frame_seq ahead of the poses: no lockstep wait
    h.goal()
    h.pose(10, stamp=2.9)  # grid 2.9 s old in sim time: within grid_timeout = 3 s
    assert h.command(10).status == "ok"
    h.pose(16, stamp=3.2)  # 3.2 s old: stale
    cmd = h.command(16)
    assert (cmd.status, cmd.vx, cmd.vy, cmd.omega) == ("stale_map", 0, 0, 0)
    assert "map data 3.20 s old" in (h.bus.status.last_error or "")
    assert h.bus.status.state == "degraded"


def test_map_age_is_the_age_of_the_library_not_of_the_grid_message(lockstep: Harness) -> None:
    """A grid whose header is new (the newest library's stamp and frame) but whose content
    was built from a library 3.2 s older is a stale map, whatever its header says."""
    h = lockstep
    h.goal()
    old = disk_grid(0, 0.0)
    h.put_grid(old.model_copy(update={"stamp": 3.2, "frame_seq": 16}))
    h.pose(16, stamp=3.2)
    cmd = h.command(16)
    assert (cmd.status, cmd.vx, cmd.vy, cmd.omega) == ("stale_map", 0, 0, 0)
    h.grid(17)  # a grid built from frame 17's library
    h.pose(17)
    assert h.command(17).status == "ok"


def test_a_degraded_grid_stops_the_robot_with_the_cbf_reason(lockstep: Harness) -> None:
    """The CBF re-sent its last good grid for a library it rejected: the controller stops
    at once (stale_map) although the data is young, and says why in its status."""
    h = lockstep
    h.goal()
    h.grid(3)
    h.pose(3)
    assert h.command(3).status == "ok"
    reason = "library seq 4 rejected: objects: duplicate id 2"
    resent = disk_grid(3, 0.6).model_copy(update={"stamp": 0.8, "frame_seq": 4, "degraded": reason})
    h.put_grid(resent)
    h.pose(4)
    cmd = h.command(4)
    assert (cmd.status, cmd.vx, cmd.vy, cmd.omega) == ("stale_map", 0, 0, 0)
    last_error = h.bus.status.last_error or ""
    assert "cbf degraded" in last_error and reason in last_error
    assert h.state == "degraded" and h.counter("status.stale_map") == 1
    h.grid(5)  # the CBF builds from the newest library again
    h.pose(5)
    assert h.command(5).status == "ok"
    assert h.state == "running"


def test_a_resent_grid_of_the_same_library_does_not_renew_the_map_in_wall_time() -> None:
    grid_timeout = 0.3
    with Harness(["clock=realtime", f"grid_timeout={grid_timeout}"]) as h:
        base = disk_grid(0, 0.0)
        h.put_grid(base)
        t_data = time.time()
        h.goal()
        n = iter(range(10_000))

        def stale() -> VelocityCommand | None:
            k = next(n)
            # the same library's grid again, with a new header each time (as the CBF
            # re-sends it), and a pose at the same sim time: only wall time ages the data
            h.put_grid(base.model_copy(update={"frame_seq": k}))
            h.pose(k, stamp=0.0)
            c = h.command(k)
            return c if c.status == "stale_map" else None

        cmd = wait_for(stale, 10.0, "wall-clock map staleness")
        assert cmd.wall_time - t_data >= grid_timeout - 0.01


def test_grid_not_renewed_in_wall_time_is_stale() -> None:
    grid_timeout = 0.3
    with Harness(["clock=realtime", f"grid_timeout={grid_timeout}"]) as h:
        h.grid(0, stamp=0.0)
        t_grid = time.time()
        h.goal()
        n = iter(range(10_000))

        def stale() -> VelocityCommand | None:
            k = next(n)
            h.pose(k, stamp=0.0)  # same sim time as the grid: only wall time ages it
            c = h.command(k)
            return c if c.status == "stale_map" else None

        cmd = wait_for(stale, 10.0, "wall-clock grid staleness")
        assert cmd.wall_time - t_grid >= grid_timeout - 0.01
        h.grid(1, stamp=0.0)
        h.pose(next(n), stamp=0.0)
        assert h.command().status == "ok"


def test_goal_reached_is_zero_and_a_new_goal_drives_again(lockstep: Harness) -> None:
    h = lockstep
    h.grid(10)  # derived from a frame ahead of the poses: no lockstep wait
    h.goal(x=0.1, y=0.05, tolerance=0.2)  # 0.11 m away: inside the tolerance, not at the goal
    h.pose(0)
    cmd = h.command(0)
    assert cmd.status == "ok" and cmd.vx > 0.0 and cmd.vy > 0.0  # drives on to the goal
    h.goal(x=0.03, y=0.04, tolerance=0.2)  # 0.05 m: within goal_settle_fraction 0.25 of 0.2
    h.pose(1)
    cmd = h.command(1)
    assert (cmd.status, cmd.vx, cmd.vy, cmd.omega) == ("goal_reached", 0, 0, 0)
    h.pose(2, x=-0.1)  # estimate jitter inside the tolerance: it holds still
    assert h.command(2).status == "goal_reached"
    h.goal()
    h.pose(3)
    assert h.command(3).status == "ok"
    h.goal(x=0.0, y=0.0, theta=1.0, tolerance=0.2)  # position reached, heading not
    h.pose(4)
    turning = h.command(4)
    assert turning.status == "ok" and turning.omega > 0.1


def test_live_settings_switch_to_the_state_baseline(lockstep: Harness) -> None:
    h = lockstep
    h.grid(10)  # derived from a frame ahead of the poses: no lockstep wait
    h.goal()
    h.pose(0)
    h.command(0)
    assert wait_for(h.plans.take, 10.0, "plan 0").controller == "cbf"
    h.settings(controller="state")
    h.settings(gamma_bar=0.03, horizon=10)  # back to back: both applied, in order
    wait_for(lambda: h.counter("settings_applied") == 2, 10.0, "settings applied")
    h.pose(1)
    h.command(1)
    plan = wait_for(h.plans.take, 10.0, "plan 1")
    assert (plan.controller, plan.gamma, plan.inputs.shape) == ("state", 0.03, (10, 3))


@pytest.mark.parametrize(
    "values",
    [
        {"gamma_bar": 5.0},  # out of range
        {"controller": "state", "gamma_bar": 0.0},  # all or nothing: the valid key is not applied
        {"no_such_setting": 1},
        {"Q.3": 1.0},  # index out of range
        {"gamma_bar": "0.05"},  # strict: a string is not a number
        {"horizon": True},  # strict: a bool is not an integer
    ],
)
def test_a_bad_settings_update_is_counted_and_ignored(
    lockstep: Harness, values: dict[str, Any]
) -> None:
    h = lockstep
    h.grid(0)
    h.goal()
    h.settings(**values)
    wait_for(lambda: h.counter("settings_rejected") == 1, 10.0, "settings rejected")
    h.pose(0)
    assert h.command(0).status == "ok"
    plan = wait_for(h.plans.take, 10.0, "plan")
    assert (plan.controller, plan.gamma) == ("cbf", 0.1)
    assert h.counter("settings_applied") == 0


def test_settings_update_for_another_service_is_rejected(lockstep: Harness) -> None:
    h = lockstep
    h.update({"gamma_bar": 0.05}, service="cbf")
    wait_for(lambda: h.counter("settings_rejected") == 1, 10.0, "settings rejected")
    assert h.node.settings.gamma_bar == 0.1


def test_updated_settings_sets_tuple_elements_and_whole_tuples() -> None:
    s = ControllerSettings()
    assert updated_settings(s, {"Q.1": 3.0}).Q == (1.0, 3.0, 0.5)
    assert updated_settings(s, {"u_max": "[0.3, 0.3, 0.8]"}).u_max == (0.3, 0.3, 0.8)
    assert updated_settings(s, {"clock": "realtime", "grid_wait": 0.5}).grid_wait == 0.5
    with pytest.raises(SettingsError, match="R"):
        updated_settings(s, {"R.0": 0.0})  # R must stay > 0
    assert s.Q == (1.0, 1.0, 0.5)  # the original is untouched


def test_a_bad_grid_is_counted_and_the_previous_one_kept(lockstep: Harness) -> None:
    h = lockstep
    good = h.grid(0)
    h.goal()
    wait_for(lambda: h.node.grid is not None, 10.0, "the good grid taken")
    empty = np.zeros((0, 4), np.float32)
    h.put_grid(
        CbfGrid(
            origin=[0.0, 0.0],
            resolution=0.05,
            h=empty,
            object_id=np.zeros((0, 4), np.int32),
            mode="semantic",
            params=PARAMS,
            library_seq=0,
            frame_seq=1,
            library_stamp=0.0,
            library_frame_seq=1,
        )
    )
    wait_for(lambda: h.counter("grid_rejected") == 1, 10.0, "grid rejected")
    h.pose(0)
    cmd = h.command(0)
    assert cmd.status == "ok" and cmd.grid_seq == good.seq


def test_an_exception_stops_the_robot_and_the_loop_goes_on(
    lockstep: Harness, monkeypatch: pytest.MonkeyPatch
) -> None:
    h = lockstep
    h.grid(10)  # derived from a frame ahead of the poses: no lockstep wait
    h.goal()
    h.pose(0)
    assert h.command(0).status == "ok"

    def boom(*args: object) -> None:
        raise RuntimeError("solver exploded")

    monkeypatch.setattr(h.node.mpc, "step", boom)
    h.pose(1, x=0.1)
    cmd = h.command(1)
    assert (cmd.status, cmd.vx, cmd.vy, cmd.omega, cmd.frame_seq) == ("fallback", 0, 0, 0, 1)
    assert h.counter("errors") == 1 and "solver exploded" in (h.bus.status.last_error or "")
    states = [h.bus.status.state]
    monkeypatch.undo()
    h.pose(2, x=0.1)
    assert h.command(2).status == "ok"
    states.append(h.bus.status.state)
    assert states == ["degraded", "running"]


def test_closed_loop_on_the_fake_bus_reaches_the_goal_safely(lockstep: Harness) -> None:
    h = lockstep
    field = field_of(disk_grid())
    h.goal(tolerance=0.1)
    statuses, poses = h.drive(120)
    x = poses[-1]
    h_min = float(field.value(poses[1:, :2]).min())
    y_max = float(np.abs(poses[1:, 1]).max())
    assert statuses[-1] == "goal_reached"
    # it drove to the goal, not to the rim of the 0.1 m circle: within 0.25 of it
    assert np.hypot(x[0] - GOAL_XY[0], x[1] - GOAL_XY[1]) <= 0.025
    # the straight line passes 0.05 m from the centre (h = -1.5): the robot went round, inside
    # the cautious band (h < 1.8) but never into h < 0
    assert 0.0 <= h_min < 1.0
    assert y_max >= 0.5
    assert set(statuses[:-1]) <= {"ok", "slack"}


def test_a_goal_the_cbf_keeps_it_from_settles_inside_the_tolerance(lockstep: Harness) -> None:
    """The goal is the disk's centre, tolerance 0.8 m: the CBF stops the robot near the
    zero level (0.55 m from the centre), short of 0.25 x 0.8 = 0.2 m. Inside the tolerance
    and no longer getting closer it settles: 'goal_reached', zero, instead of pushing on."""
    h = lockstep
    field = field_of(disk_grid())
    h.goal(x=CENTRE[0], y=CENTRE[1], tolerance=0.8)
    statuses, poses = h.drive(300)
    x = poses[-1]
    assert float(field.value(poses[1:, :2]).min()) >= -1e-3
    assert statuses[-1] == "goal_reached", statuses[-5:]
    d = float(np.hypot(x[0] - CENTRE[0], x[1] - CENTRE[1]))
    assert 0.2 < d <= 0.8
