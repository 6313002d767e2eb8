"""Typed settings of the dashboard service."""

from __future__ import annotations

from typing import Annotated

from pydantic import BaseModel, ConfigDict, Field, model_validator

from schemas.messages import STATUS_STALE_AFTER
from services.foundation.constraints import Finite
from services.foundation.registry import PIPELINE

LayerRate = Annotated[float, Field(gt=0.0, le=30.0)]
"""The most a decimated layer is redrawn, Hz."""


class DashboardSettings(BaseModel):
    """Where the viser server listens and how often each layer is refreshed.

    The render loop runs at ``render_rate`` and takes the newest message of every stream;
    heavy layers have their own lower rates and are only rebuilt when their stream's
    ``seq`` changed.
    """

    model_config = ConfigDict(extra="forbid", frozen=True, use_attribute_docstrings=True)

    host: str = Field("127.0.0.1", min_length=1)
    """address the viser HTTP/websocket server binds"""
    port: int = Field(8080, ge=1, le=65535)
    """viser server port"""
    render_rate: float = Field(10.0, gt=0.0, le=60.0)
    """render loop rate (robot, trajectories, plan), Hz"""
    heatmap_rate: LayerRate = 2.0
    """max rate of the CBF heat map and contours, Hz"""
    library_rate: LayerRate = 2.0
    """max rate of the mapped-object layer and table, Hz"""
    cloud_rate: LayerRate = 5.0
    """max rate of the observation point clouds, Hz"""
    image_rate: LayerRate = 2.0
    """max rate of the camera image and depth panel, Hz"""
    plot_rate: float = Field(1.0, gt=0.0, le=10.0)
    """max rate of the consistency/clearance plots, Hz"""
    panel_rate: LayerRate = 2.0
    """max rate of the text panels (health, status), Hz"""
    trajectory_length: int = Field(2000, ge=2, le=100_000)
    """poses kept per trajectory (oldest dropped)"""
    trajectory_min_step: float = Field(0.01, ge=0.0, le=1.0)
    """a pose closer than this to the last kept one is not appended, m"""
    max_cloud_points: int = Field(20_000, ge=100, le=1_000_000)
    """observation points drawn (subsampled), 1"""
    max_surface_points: int = Field(40_000, ge=100, le=2_000_000)
    """mapped-object surface points drawn, 1"""
    plot_window: float = Field(60.0, gt=0.0, le=3600.0)
    """time span of the live plots, s (sim time)"""
    plot_width: int = Field(400, ge=100, le=2000)
    """plot image width, px"""
    plot_height: int = Field(220, ge=80, le=2000)
    """plot image height, px"""
    depth_max: float = Field(8.0, gt=0.0, le=100.0)
    """depth mapped to the end of the colour scale, m"""
    heatmap_alpha: float = Field(0.75, ge=0.0, le=1.0)
    """opacity of the heat map where h <= 0, 1"""
    goal_tolerance: float = Field(0.2, gt=0.0, le=5.0)
    """tolerance of sent goals, m"""
    floor_size: float = Field(20.0, gt=0.0, le=1000.0)
    """side of the floor grid, m"""
    robot_radius: float = Field(0.25, gt=0.0, le=5.0)
    """footprint disk radius, m"""
    camera_position: tuple[Finite, Finite, Finite] | None = None
    """initial camera position of new browser tabs (world frame), m; None: framed on the robot, the
    goal and the objects at the first truth"""
    camera_look_at: tuple[Finite, Finite, Finite] | None = None
    """point the initial camera looks at (world frame), m; with camera_position"""
    expected_services: tuple[str, ...] = PIPELINE
    """services listed in the health panel even before they appear"""
    scenario: str | None = Field(None, min_length=1)
    """scenario (shipped name or path) whose goal the dashboard publishes (latched) when it starts;
    its own 'Load scenario' reset sets it, so the reset stack drives to the new scenario's goal"""
    classes: str | None = Field(None, min_length=1)
    """class table file (TOML, schemas/classes.py) that 'Load scenario' checks a scenario against,
    the simulator's; None = the one the scenario's settings.classes names, else the shipped table"""
    status_timeout: float = Field(STATUS_STALE_AFTER, gt=0.0, le=60.0)
    """a status older than this is shown as stale, s"""

    @model_validator(mode="after")
    def _camera_pair(self) -> DashboardSettings:
        if (self.camera_position is None) != (self.camera_look_at is None):
            raise ValueError("camera_position, camera_look_at: give both or neither")
        if self.camera_position is not None and self.camera_position == self.camera_look_at:
            raise ValueError("camera_look_at: must differ from camera_position")
        return self
