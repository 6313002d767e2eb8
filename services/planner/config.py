"""Typed settings of the planner service (cost map, search, shortening, replanning)."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field


class PlannerSettings(BaseModel):
    """Parameters of the global planner.

    The cost map is built from the CBF grid (``services.planner.costmap``): a cell's cost
    density is 1 in free space, rises inside the cautious band (0 < h < cutoff) as h
    falls, and is infinite (blocked) where h <= ``block_h``. Path costs are density
    integrated over length (m).
    """

    model_config = ConfigDict(extra="forbid", frozen=True, use_attribute_docstrings=True)

    resolution: float = Field(default=0.1, gt=0.0, le=2.0)
    """Planning cell size, m. The CBF grid is pooled to it by taking the smallest h of each block
    (never less safe); rounded to a whole multiple of the grid's cell. 0.1 m keeps a 10 m x 10 m
    search within a few EDTs of the grid (benchmarks/bench_planner.py)."""
    block_h: float = Field(default=0.0, ge=0.0, le=5.0)
    """Cells with h <= block_h are blocked. h is the CBF at the robot's centre, so h <= 0 already
    holds the robot's radius and the object-aware margins."""
    band_weight: float = Field(default=1.0, ge=0.0, le=1000.0)
    """Extra cost density at h -> 0 inside the cautious band (free space costs 1). Light by default:
    the path prefers the side with more room (more from likely-dynamic objects) but leaves the
    margins to the CBF, so the local controller's behaviour near objects (the gamma_bar sweep, the
    narrow_gap asymmetry) stays the paper's; 4 kept corridor's path 0.2 m further from the drawer,
    where the CBF was no longer active and gamma_bar made no difference."""
    band_power: float = Field(default=2.0, gt=0.0, le=10.0)
    """Shape of the band cost: 1 + band_weight ((cutoff - h) / cutoff)^power."""
    unobserved_cost: float = Field(default=1.0, ge=1.0, le=1000.0)
    """Cost density of space the map says nothing about (outside the CBF grid). 1 = as free space
    (optimistic, the default); larger values prefer known space."""
    window_margin: float = Field(default=1.5, ge=0.0, le=50.0)
    """The search window: CBF grid, robot and goal, grown by this much, m."""
    max_cells: int = Field(default=1_000_000, gt=0)
    """Largest search window, planning cells."""
    connectivity: Literal[4, 8] = 8
    """Neighbours of a cell in the search (8: diagonal moves too)."""
    shortcut_tolerance: float = Field(default=0.02, ge=0.0, le=1.0)
    """Line-of-sight shortening replaces a piece of the cell path by a straight segment when the
    segment is free and costs at most (1 + this) times the piece."""
    escape_radius: float = Field(default=0.6, ge=0.0, le=5.0)
    """When the robot stands in a blocked cell (e.g. an object moved next to it), blocked cells
    within this radius get escape_cost, so a path out exists, m."""
    escape_cost: float = Field(default=50.0, ge=1.0, le=1e6)
    """See escape_radius."""
    replan_period: float = Field(default=5.0, gt=0.0, le=3600.0)
    """Replan when the path is older than this, s of simulation time."""
    replan_cost_increase: float = Field(default=0.1, ge=0.0, le=100.0)
    """Replan when the current path, evaluated on the new cost map, costs more than (1 + this) times
    what it cost when planned, or crosses a blocked cell (an object appeared, moved or its unsafe
    region grew across the path)."""
    pose_wait: float = Field(default=0.25, gt=0.0, le=30.0)
    """Longest wall time (s) a grid waits for the pose of its own frame. The pose is sent
    before the frame's grid exists, but on another route, so under load it can arrive after
    it; past the wait (or once the next grid comes) the newest earlier pose is used
    (``pose_wait_timeouts``). Keep it well under the controller's ``path_wait``."""
    stuck_radius: float = Field(default=1.0, gt=0.0, le=10.0)
    """Radius of the region penalised around the robot when it is stuck, m."""
    stuck_cost: float = Field(default=20.0, ge=0.0, le=1e6)
    """Extra cost density inside a stuck region."""
    stuck_memory: float = Field(default=60.0, gt=0.0, le=3600.0)
    """How long a stuck region stays penalised, s of simulation time."""
    stuck_regions: int = Field(default=8, ge=1, le=1000)
    """Most stuck regions remembered (oldest dropped)."""
