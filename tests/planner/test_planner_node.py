"""The planner's bus shell on a fake bus: one Path per grid, stuck replans, bad input."""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import pytest

from schemas.keys import CBF_GRID, CMD_VEL, GOAL, PATH, POSE
from schemas.messages import (
    CbfGrid,
    CbfParams,
    Goal,
    Path,
    PoseEstimate,
)
from services.planner.config import PlannerSettings
from services.planner.node import PlannerNode
from tests.node_harness import NodeHarness
from tests.planner.test_planner_core import RES, u_field
from tests.schemas.samples import velocity_command
from tests.util import wait_for

PARAMS = CbfParams(theta_z=1.0, theta_zero=0.15, cutoff=1.8, bias=0.75, lambda_c=3.0, lambda_s=2.0)


class Harness(NodeHarness[PlannerNode]):
    """A planner node on the fake hub, and the test's side of the wire (peer "test")."""

    def __init__(self, settings: PlannerSettings | None = None) -> None:
        node_settings = settings or PlannerSettings()
        super().__init__("planner", lambda bus: PlannerNode(bus, node_settings))
        self.paths = self.peer("test").queue(PATH, maxlen=1000)
        self.h, _, _ = u_field()

    def frame(self, n: int, x: float = 0.5, h: np.ndarray | None = None) -> Path:
        """Pose then grid of frame n, as the pipeline sends them; the path for frame n."""
        self.pose(n, x)
        self.grid(n, h)
        return self.path_of(n)

    def pose(self, n: int, x: float) -> None:
        """The pose of frame n (at y 0, heading 0)."""
        self.publish("test", POSE, PoseEstimate(x=x, y=0.0, theta=0.0, frame_seq=n, stamp=0.2 * n))

    def grid(self, n: int, h: np.ndarray | None = None) -> None:
        """The grid of frame n (``h``, else the U field)."""
        hh = self.h if h is None else h
        self.publish(
            "test",
            CBF_GRID,
            CbfGrid(
                origin=[-0.5, -4.5],
                resolution=RES,
                h=hh,
                object_id=np.full(hh.shape, -1, np.int32),
                mode="semantic",
                params=PARAMS,
                library_seq=n,
                library_stamp=0.2 * n,
                library_frame_seq=n,
                frame_seq=n,
                stamp=0.2 * n,
            ),
        )

    def path_of(self, n: int) -> Path:
        """The path the node publishes for frame n."""

        def path_n() -> Path | None:
            while (p := self.paths.take()) is not None:
                if p.frame_seq == n:
                    return p
            return None

        return wait_for(path_n, 10.0, f"path of frame {n}")


@pytest.fixture
def harness() -> Iterator[Harness]:
    with Harness() as h:
        yield h


def test_one_path_per_grid_planned_then_kept(harness: Harness) -> None:
    h = harness
    none = h.frame(3)  # no goal yet: the answer names the grid it is for
    assert none.status == "no_goal" and none.goal is None and none.waypoints.shape == (0, 2)
    assert none.library_seq == 3 and none.planned_stamp == none.stamp == pytest.approx(0.6)
    assert none.length == none.cost == 0.0 and none.reason == ""
    h.publish("test", GOAL, Goal(x=7.5, y=0.0))
    wait_for(lambda: h.node.goal is not None, 5.0, "goal taken")
    first = h.frame(1)
    assert first.status == "ok" and first.reason == "first" and first.library_seq == 1
    assert first.goal == [7.5, 0.0] and first.stamp == pytest.approx(0.2)
    np.testing.assert_allclose(first.waypoints[0], [0.5, 0.0])
    np.testing.assert_allclose(first.waypoints[-1], [7.5, 0.0])
    assert np.max(np.abs(first.waypoints[:, 1])) > 2.3  # round an arm of the U
    kept = h.frame(2, x=0.6)
    assert kept.planned_stamp == first.planned_stamp and kept.library_seq == 1
    np.testing.assert_array_equal(kept.waypoints, first.waypoints)
    assert h.bus.status.get("plans") == 1 and h.bus.status.get("paths_published") == 3


def test_a_stuck_command_makes_a_replan_with_the_region_penalised(harness: Harness) -> None:
    h = harness
    h.publish("test", GOAL, Goal(x=7.5, y=0.0))
    wait_for(lambda: h.node.goal is not None, 5.0, "goal taken")
    h.frame(1)
    h.publish(
        "test",
        CMD_VEL,
        velocity_command(
            status="stuck", solve_ms=1.0, h=1.0, pose_seq=1, grid_seq=1, frame_seq=1, stamp=0.2
        ),
    )
    wait_for(lambda: h.node.commands.peek() is not None, 5.0, "command in")
    p = h.frame(2)
    assert p.reason == "stuck" and p.planned_stamp == pytest.approx(0.4)
    assert h.bus.status.get("replan.stuck") == 1 and h.bus.status.get("stuck_reports") == 1


def test_a_bad_grid_is_counted_and_the_last_path_goes_out_again() -> None:
    with Harness(PlannerSettings(max_cells=20_000)) as h:
        h.publish("test", GOAL, Goal(x=7.5, y=0.0))
        wait_for(lambda: h.node.goal is not None, 5.0, "goal taken")
        good = h.frame(1)
        assert good.status == "ok"
        big = np.full((400, 400), 1.8, np.float32)  # 20 m x 20 m: over max_cells at 0.1 m
        again = h.frame(2, h=big)
        assert h.bus.status.get("grids_rejected") == 1 and h.bus.status.state == "degraded"
        assert again.planned_stamp == good.planned_stamp and again.frame_seq == 2
        assert "max_cells" in (h.bus.status.last_error or "")


def test_live_settings_all_or_nothing(harness: Harness) -> None:
    h = harness
    h.update({"band_weight": 8.0})
    h.update({"resolution": -1.0})
    wait_for(lambda: h.bus.status.get("settings_rejected") == 1, 5.0, "rejection")
    assert h.bus.status.get("settings_applied") == 1
    assert h.node.settings.band_weight == 8.0 and h.node.settings.resolution == 0.1


def test_path_message_refuses_inconsistent_waypoints_by_name() -> None:
    from pydantic import ValidationError

    kw = {"goal": [1.0, 0.0], "length": 1.0, "cost": 1.0, "library_seq": 0, "planned_stamp": 0.0}
    with pytest.raises(ValidationError, match="waypoints: status ok needs >= 2"):
        Path(status="ok", waypoints=np.zeros((1, 2)), **kw)  # type: ignore[arg-type]
    with pytest.raises(ValidationError, match="waypoints: status no_path carries none"):
        Path(status="no_path", waypoints=np.zeros((2, 2)), **kw)  # type: ignore[arg-type]
    with pytest.raises(ValidationError, match="waypoints"):
        Path(status="ok", waypoints=np.zeros((3, 3)), **kw)  # type: ignore[arg-type]


def test_a_goal_before_any_grid_is_answered_with_no_map(harness: Harness) -> None:
    h = harness
    h.publish("test", GOAL, Goal(x=7.5, y=0.0))
    p = wait_for(h.paths.take, 5.0, "the no_map answer")
    assert p.status == "no_map" and p.goal == [7.5, 0.0] and p.waypoints.shape == (0, 2)


def test_a_grid_that_comes_before_its_frames_pose_waits_for_it(harness: Harness) -> None:
    # under load the pose of frame n (sent first, on another route) can arrive after grid
    # n; planning from pose n - 1 then made a shared-stack episode differ from a fresh one
    h = harness
    h.publish("test", GOAL, Goal(x=7.5, y=0.0))
    wait_for(lambda: h.node.goal is not None, 5.0, "goal taken")
    h.pose(1, 0.3)
    h.grid(2)  # before its pose
    wait_for(lambda: h.node.pending is not None, 5.0, "the grid taken, waiting")
    h.pose(2, 0.8)
    path = h.path_of(2)
    assert path.status == "ok" and path.reason == "first"
    np.testing.assert_allclose(path.waypoints[0], [0.8, 0.0])  # from pose 2, not pose 1
    assert h.bus.status.get("pose_wait_timeouts") == 0


def test_a_pose_that_does_not_come_in_pose_wait_is_replaced_by_the_newest_earlier() -> None:
    with Harness(PlannerSettings(pose_wait=0.05)) as h:
        h.publish("test", GOAL, Goal(x=7.5, y=0.0))
        wait_for(lambda: h.node.goal is not None, 5.0, "goal taken")
        h.pose(1, 0.3)
        h.grid(2)  # its pose never comes
        path = h.path_of(2)
        np.testing.assert_allclose(path.waypoints[0], [0.3, 0.0])
        assert h.bus.status.get("pose_wait_timeouts") == 1


def test_a_later_grid_ends_the_wait_so_every_grid_is_answered(harness: Harness) -> None:
    h = harness
    h.pose(1, 0.3)
    h.grid(2)  # no pose 2 yet: waits
    wait_for(lambda: h.node.pending is not None, 5.0, "the grid taken, waiting")
    h.grid(3)  # the next frame's grid: grid 2 is answered at once, from pose 1
    assert h.path_of(2).frame_seq == 2
    h.pose(3, 0.9)
    assert h.path_of(3).frame_seq == 3
    assert h.bus.status.get("paths_published") == 2
