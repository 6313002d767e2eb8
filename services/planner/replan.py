"""When to replan, and the planner's memory between grids (pure).

:class:`GlobalPlanner` gets one :class:`PlanRequest` per CBF grid and answers with the
path to publish for that grid: a new plan, or the current path kept after it has been
checked against the new grid. Rules, in order (``Plan.reason``):

* ``first``: no path yet; ``retry``: the last answer was not ``ok`` (every grid retries);
* ``goal``: the goal changed (position or tolerance moved by more than 1 mm);
* ``stuck``: the controller reported ``stuck``; the region around the robot (a disk of
  ``stuck_radius``) gets ``stuck_cost`` extra density for ``stuck_memory`` s, so the new
  path leads elsewhere;
* ``map``: the current path, evaluated on the new cost map, crosses a blocked cell or
  costs more than ``(1 + replan_cost_increase)`` times its cost when planned (an object
  appeared, moved, or its unsafe region grew across the path);
* ``age``: the path is older than ``replan_period`` s.

Everything is in simulation time and depends only on the requests, so two lockstep runs
give the same paths.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
import numpy.typing as npt

from services.planner.config import PlannerSettings
from services.planner.costmap import CostMap, Penalty, build_costmap
from services.planner.search import SearchResult, path_cost, plan


@dataclass(frozen=True, eq=False)
class PlanRequest:
    """One grid's worth of input."""

    h: npt.NDArray[np.floating]
    """CBF grid (ny, nx) [iy, ix]."""
    origin: tuple[float, float]
    """Centre of grid cell [0, 0], world frame, m."""
    resolution: float
    """Grid cell, m."""
    cutoff: float
    """The grid's theta_cutoff."""
    library_seq: int
    """seq of the library the grid was built from."""
    stamp: float
    """Simulation time of the grid, s."""
    robot: tuple[float, float]
    """Robot position [x, y], m (the pose of the grid's frame)."""
    goal: tuple[float, float] | None
    """Goal [x, y], m, or None."""
    stuck: bool = False
    """The controller's latest command said ``stuck``."""


OutcomeStatus = Literal["ok", "no_path", "goal_blocked", "no_goal"]


@dataclass(frozen=True, eq=False)
class Plan:
    """A search made for one grid: its result, what it was searched on, and why."""

    search: SearchResult
    goal: tuple[float, float]
    """The goal searched for [x, y], m."""
    library_seq: int
    """seq of the library the grid searched on was built from."""
    planned_stamp: float
    """Simulation time of that grid, s."""
    reason: str
    """The rule that called for the search (the list above)."""


@dataclass(frozen=True, eq=False)
class PathOutcome:
    """The answer to one grid: the plan in force, and whether this grid searched it."""

    plan: Plan | None
    """None: there is no goal."""
    replanned: bool
    """True if this grid was searched (False: the kept plan, or no goal)."""

    @property
    def status(self) -> OutcomeStatus:
        """The plan's search status, or ``no_goal``."""
        return "no_goal" if self.plan is None else self.plan.search.status


@dataclass
class GlobalPlanner:
    """Replanning rules and stuck memory around :func:`services.planner.search.plan`."""

    settings: PlannerSettings
    current: Plan | None = None
    stuck_at: list[tuple[float, float, float]] = field(default_factory=list)
    """Stuck regions (x, y, sim time), oldest first."""
    last_costmap: CostMap | None = None

    def penalties(self, now: float) -> list[Penalty]:
        """The stuck regions still remembered at ``now`` (s), as cost-density disks."""
        s = self.settings
        self.stuck_at = [r for r in self.stuck_at if now - r[2] <= s.stuck_memory]
        return [Penalty(x, y, s.stuck_radius, s.stuck_cost) for x, y, _ in self.stuck_at]

    def _note_stuck(self, req: PlanRequest) -> bool:
        """Remember a stuck region at the robot; False if one was just added there."""
        x, y = req.robot
        for rx, ry, t in self.stuck_at:
            near = math.hypot(x - rx, y - ry) < 0.5 * self.settings.stuck_radius
            if near and req.stamp - t < 1.0:
                return False
        self.stuck_at.append((x, y, req.stamp))
        del self.stuck_at[: max(0, len(self.stuck_at) - self.settings.stuck_regions)]
        return True

    def reason(self, req: PlanRequest, cmap: CostMap, stuck: bool) -> str | None:
        """Why the current path must be replanned for ``req`` on ``cmap``, or None.

        None keeps it; ``stuck``: a new stuck region was noted for this request.
        """
        cur = self.current
        assert req.goal is not None
        if cur is None:
            return "first"
        if cur.search.status != "ok":
            return "retry"
        if math.hypot(req.goal[0] - cur.goal[0], req.goal[1] - cur.goal[1]) > 1e-3:
            return "goal"
        if stuck:
            return "stuck"
        cost, blocked = path_cost(cmap, cur.search.waypoints)
        if blocked or cost > cur.search.cost * (1.0 + self.settings.replan_cost_increase) + 1e-9:
            return "map"
        if req.stamp - cur.planned_stamp >= self.settings.replan_period:
            return "age"
        return None

    def update(self, req: PlanRequest) -> PathOutcome:
        """The path for one grid. Raises PlannerError for a bad grid or window."""
        if req.goal is None:
            self.current = None
            return PathOutcome(None, replanned=False)
        stuck = (
            req.stuck
            and self.current is not None
            and self.current.search.status == "ok"
            and self._note_stuck(req)
        )
        cmap = build_costmap(
            req.h,
            req.origin,
            req.resolution,
            req.cutoff,
            self.settings,
            include=[req.robot, req.goal],
            penalties=self.penalties(req.stamp),
            escape_from=req.robot,
        )
        self.last_costmap = cmap
        why = self.reason(req, cmap, stuck)
        if why is None:
            return PathOutcome(self.current, replanned=False)
        search = plan(
            cmap,
            np.asarray(req.robot, dtype=np.float64),
            np.asarray(req.goal, dtype=np.float64),
            self.settings,
        )
        self.current = Plan(search, req.goal, req.library_seq, req.stamp, why)
        return PathOutcome(self.current, replanned=True)
