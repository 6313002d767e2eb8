"""The planner's bus shell: grid, pose, goal and the controller's status in; Path/1 out.

Inputs: CbfGrid/1 on ``cbf/grid`` (latest wins), PoseEstimate/1 on ``perception/pose`` (the
last poses are kept by frame), Goal/1 on ``goal``, VelocityCommand/1 on
``controller/cmd_vel`` (only its ``status``: ``stuck`` asks for a replan around the stuck
region) and SettingsUpdate/1 on ``settings/planner``. Output: Path/1 on ``planner/path``.

Frame chain (lockstep): one Path per grid, with the grid's ``stamp`` and ``frame_seq``. The
path for frame n is planned on, or checked against, grid n (built from frame n's
library) from the robot's pose of frame n. Perception sends that pose before the mapper
and the CBF service have run on the frame, but on another route, so under load it can
arrive after grid n: such a grid waits for it (a :class:`LockstepGate`, up to
``pose_wait`` s of wall time, or until the next grid comes; then the newest earlier
pose is used, counted in ``pose_wait_timeouts``), since a path planned from pose n - 1
makes two lockstep runs differ. A ``stuck`` taken into account is the controller's
command of an earlier frame. So the controller's command for frame n uses grid n and the
path derived from grid n, and two lockstep runs give the same paths. Without a goal the
answer is ``no_goal``; a goal with no grid yet is answered at once with ``no_map``.

A grid the core refuses (PlannerError: a bad shape, a window over ``max_cells``) is
counted in ``grids_rejected``, the state becomes ``degraded`` and the current path (if
any, else ``no_map``) is published for that frame, so the chain keeps flowing.

Live settings (`services.runtime.LiveSettings`: SettingsUpdate with ``service ==
"planner"``, dotted keys as ``--set``): all or nothing, re-validated strictly; an applied
update forgets the current path, so the next grid is planned afresh (reason ``first``).
Counted: ``settings_applied``, ``settings_rejected`` (the reason in ``last_error``, logged
once).

Counters: ``paths_published``, ``plans`` (searches), ``replan.<reason>``,
``status.<status>`` (per published path), ``plan_us_last`` / ``plan_us_avg`` (a grid's
cost map, check and search, microseconds), ``stuck_reports``, ``no_pose`` (grids before
any pose: nothing published), ``pose_wait_timeouts``, ``grids_rejected``, ``errors``.
"""

from __future__ import annotations

import threading
import time

import numpy as np

from schemas.keys import CBF_GRID, CMD_VEL, GOAL, PATH, POSE
from schemas.messages import CbfGrid, Goal, Path, PathStatus, PoseEstimate, VelocityCommand
from services.bus import Bus, Latest, Queue
from services.planner.config import PlannerSettings
from services.planner.errors import PlannerError
from services.planner.replan import GlobalPlanner, Plan, PlanRequest
from services.runtime import ReactiveNode, start_node
from services.runtime.lockstep import LockstepGate

AVG_WEIGHT = 0.2
"""Weight of the newest grid in ``plan_us_avg``."""
POSES_KEPT = 64
"""Poses remembered by frame (a grid is several frames behind its pose at most)."""


def no_path_message(
    status: PathStatus, goal: list[float] | None, library_seq: int, planned_stamp: float
) -> Path:
    """A Path without waypoints: ``no_goal``, or ``no_map`` before any grid could be used."""
    return Path(
        status=status,
        goal=goal,
        waypoints=np.zeros((0, 2)),
        length=0.0,
        cost=0.0,
        library_seq=library_seq,
        planned_stamp=planned_stamp,
    )


def path_message(plan: Plan | None, goal: tuple[float, float] | None, grid: CbfGrid) -> Path:
    """The wire Path for ``grid`` (its stamp and frame_seq): ``plan``, or ``no_goal``."""
    if plan is None:
        msg = no_path_message("no_goal", None, grid.library_seq, grid.stamp)
    else:
        found = plan.search
        msg = Path(
            status=found.status,
            goal=None if goal is None else [float(goal[0]), float(goal[1])],
            waypoints=np.ascontiguousarray(found.waypoints, dtype=np.float64),
            length=float(found.length),
            cost=float(found.cost),
            library_seq=plan.library_seq,
            planned_stamp=float(plan.planned_stamp),
            reason=plan.reason,
        )
    msg.stamp, msg.frame_seq = grid.stamp, grid.frame_seq
    return msg


class PlannerNode(ReactiveNode[PlannerSettings]):
    """Owns the subscriptions, the settings and the :class:`GlobalPlanner`."""

    def __init__(self, bus: Bus, settings: PlannerSettings) -> None:
        super().__init__(bus, settings)
        self.planner = GlobalPlanner(settings)
        self.grids: Latest[CbfGrid] = bus.latest(CBF_GRID)
        self.poses: Queue[PoseEstimate] = bus.queue(POSE, maxlen=POSES_KEPT)
        self.goals: Latest[Goal] = bus.latest(GOAL)
        self.commands: Latest[VelocityCommand] = bus.latest(CMD_VEL)
        self.pub = bus.publisher(PATH)
        self.goal: tuple[float, float] | None = None
        self.pose_by_frame: dict[int, tuple[float, float]] = {}
        self.last: Path | None = None
        self._avg_us: float | None = None
        self.pending: CbfGrid | None = None
        """A grid waiting for the pose of its frame (at most one: the next grid ends it)."""
        self.pose_gate = LockstepGate()

    def describe(self) -> str:
        """The start-up line of the log."""
        s = self.settings
        return f"resolution {s.resolution:.3f} m, replan period {s.replan_period:.1f} s"

    # -- inputs -------------------------------------------------------------------------
    def _take_poses(self) -> None:
        for p in self.poses.drain():
            self.pose_by_frame[p.frame_seq] = (p.x, p.y)
        while len(self.pose_by_frame) > POSES_KEPT:
            del self.pose_by_frame[min(self.pose_by_frame)]

    def pose_came(self, frame_seq: int) -> bool:
        """Whether the pose of ``frame_seq`` is here, or can no longer come (a later one is)."""
        return frame_seq in self.pose_by_frame or max(self.pose_by_frame, default=-1) > frame_seq

    def pose_for(self, frame_seq: int) -> tuple[float, float] | None:
        """The pose of ``frame_seq``, else the newest one not after it, else the newest."""
        if frame_seq in self.pose_by_frame:
            return self.pose_by_frame[frame_seq]
        older = [f for f in self.pose_by_frame if f <= frame_seq]
        if older:
            return self.pose_by_frame[max(older)]
        return self.pose_by_frame[max(self.pose_by_frame)] if self.pose_by_frame else None

    # -- outputs ------------------------------------------------------------------------
    def publish(self, path: Path) -> None:
        """Send ``path`` (its header already set) and count it."""
        self.last = self.pub.put(path)
        self.bus.status.count("paths_published")
        self.bus.status.count(f"status.{path.status}")
        self.bus.status.tick()

    def handle_grid(self, grid: CbfGrid) -> None:
        """Plan (or check and keep the path) for one grid and publish the answer."""
        robot = self.pose_for(grid.frame_seq)
        if robot is None:
            self.bus.status.count("no_pose")
            return
        cmd = self.commands.take()
        stuck = cmd is not None and cmd.status == "stuck" and cmd.frame_seq < grid.frame_seq
        if stuck:
            self.bus.status.count("stuck_reports")
        req = PlanRequest(
            h=grid.h,
            origin=(grid.origin[0], grid.origin[1]),
            resolution=grid.resolution,
            cutoff=grid.params.cutoff,
            library_seq=grid.library_seq,
            stamp=grid.stamp,
            robot=robot,
            goal=self.goal,
            stuck=stuck,
        )
        t0 = time.perf_counter_ns()
        try:
            out = self.planner.update(req)
        except PlannerError as exc:
            self.bus.status.state = "degraded"
            self.bus.status.refuse("grids", f"grid seq {grid.seq}: {exc}")
            self._republish(grid)
            return
        us = (time.perf_counter_ns() - t0) // 1000
        self._avg_us = (
            float(us) if self._avg_us is None else (self._avg_us + AVG_WEIGHT * (us - self._avg_us))
        )
        self.bus.status.set("plan_us_last", int(us))
        self.bus.status.set("plan_us_avg", round(self._avg_us))
        if out.replanned and out.plan is not None:
            self.bus.status.count("plans")
            self.bus.status.count(f"replan.{out.plan.reason}")
        self.bus.status.state = "running"
        self.publish(path_message(out.plan, self.goal, grid))

    def _republish(self, grid: CbfGrid) -> None:
        if self.last is not None:
            msg = self.last.model_copy(update={"stamp": grid.stamp, "frame_seq": grid.frame_seq})
        else:
            msg = no_path_message("no_map", None, grid.library_seq, grid.stamp)
            msg.stamp, msg.frame_seq = grid.stamp, grid.frame_seq
        self.publish(msg)

    # -- loop ---------------------------------------------------------------------------
    def step(self) -> None:
        """Handle what arrived: settings first, then poses, the goal and the newest grid."""
        settings = self.live.poll()
        if settings is not None:
            self.planner = GlobalPlanner(settings)
        self._take_poses()
        goal = self.goals.take()
        grid = self.grids.take()
        if goal is not None:
            new = (goal.x, goal.y)
            changed = new != self.goal
            self.goal = new
            if changed and grid is None and self.last is None and self.pending is None:
                self.publish(no_path_message("no_map", [goal.x, goal.y], -1, goal.stamp))
        waiting = self.pending
        if waiting is not None and (
            grid is not None or self.pose_came(waiting.frame_seq) or self.pose_gate.expired()
        ):
            self.pending = None
            self.pose_gate.close()
            if not self.pose_came(waiting.frame_seq):
                self.bus.status.count("pose_wait_timeouts")
            self.handle_grid(waiting)
        if grid is not None:
            if self.pose_came(grid.frame_seq):
                self.handle_grid(grid)
            else:
                self.pending = grid
                self.pose_gate.open(grid.frame_seq, self.settings.pose_wait)


def run(bus: Bus, settings: PlannerSettings, stop: threading.Event) -> None:
    """Service entry point (`services.runtime.service_main`)."""
    start_node(bus, PlannerNode(bus, settings), stop)
