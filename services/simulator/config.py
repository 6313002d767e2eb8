"""Typed settings of the simulator service."""

from __future__ import annotations

import math
from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field

Sigma = Annotated[float, Field(ge=0.0, le=1.0)]
"""A standard deviation of odometry noise (units at its field)."""


class _Settings(BaseModel):
    model_config = ConfigDict(
        extra="forbid", validate_assignment=True, use_attribute_docstrings=True
    )


class CameraSettings(_Settings):
    """The RGB-D camera on the robot (pinhole, square pixels, OpenCV frame)."""

    width: int = Field(320, ge=16, le=640)
    """image width, px"""
    height: int = Field(240, ge=12, le=480)
    """image height, px"""
    hfov_deg: float = Field(69.0, gt=10.0, lt=150.0)
    """horizontal field of view, deg (D435 colour: 69)"""
    near: float = Field(0.1, gt=0.0, le=1.0)
    """nearest return, m (< far)"""
    far: float = Field(10.0, gt=1.0, le=50.0)
    """farthest return (max range), m"""
    mount_x: float = Field(0.2, ge=-0.5, le=0.5)
    """camera ahead of the base centre, base frame x, m"""
    mount_height: float = Field(0.4, gt=0.0, le=2.0)
    """camera above the floor, m"""
    pitch_deg: float = Field(0.0, ge=-45.0, le=45.0)
    """downward tilt of the optical axis, deg"""

    @property
    def vfov_deg(self) -> float:
        """Vertical field of view implied by ``hfov_deg`` and square pixels, deg."""
        half = math.radians(self.hfov_deg) / 2.0
        return math.degrees(2.0 * math.atan(math.tan(half) * self.height / self.width))


class OdometrySettings(_Settings):
    """Drift of the dead-reckoning odometry.

    Each step the true base-frame displacement (dx, dy, dtheta) is corrupted as
    ``d * (1 + N(0, mult_sigma)) + N(0, add_sigma * sqrt(dt))`` per component and
    integrated from the true start pose. No noise is added on steps without motion.
    Each reading sent with a frame (the localisation's input pose) carries on top of
    that an error that is not integrated, ``N(0, reading_sigma_xy)`` per axis and
    ``N(0, reading_sigma_theta)`` (e.g. camera/odometry time offset, encoder jitter).
    """

    trans_mult_sigma: Sigma = 0.02
    """relative, 1"""
    rot_mult_sigma: Sigma = 0.02
    """relative, 1"""
    trans_add_sigma: Sigma = 0.002
    """m / sqrt(s)"""
    rot_add_sigma: Sigma = 0.002
    """rad / sqrt(s)"""
    reading_sigma_xy: Sigma = 0.0
    """per-reading position error, each of x and y, m"""
    reading_sigma_theta: Sigma = 0.0
    """per-reading heading error, rad"""


class VelocityLimits(_Settings):
    """Symmetric clip of each commanded world-frame velocity component."""

    vx_max: float = Field(0.5, gt=0.0, le=5.0)
    """|vx| limit, m/s"""
    vy_max: float = Field(0.5, gt=0.0, le=5.0)
    """|vy| limit, m/s"""
    omega_max: float = Field(1.0, gt=0.0, le=10.0)
    """|omega| limit, rad/s"""


class SimulatorSettings(_Settings):
    """Everything the simulator needs besides its scenario file."""

    scenario: str = Field("corridor", min_length=1)
    """shipped name or path to TOML"""
    classes: str | None = Field(None, min_length=1)
    """class table file (TOML, schemas/classes.py); None = the one the scenario's settings.classes
    names, else the shipped table"""
    clock: Literal["lockstep", "realtime"] = "lockstep"
    """lockstep: step on the command for the last frame; realtime"""
    dt: float = Field(0.2, gt=0.0, le=1.0)
    """simulated time per step, s"""
    rate: float = Field(5.0, gt=0.0, le=100.0)
    """realtime mode: steps per wall-clock second, Hz"""
    camera: CameraSettings = Field(default_factory=CameraSettings)
    renderer: Literal["tiny", "egl"] = "tiny"
    """tiny: TinyRenderer (faster here at 320x240); egl: the EGL plugin, falls back to tiny if it
    cannot load"""
    depth_noise_sigma: float = Field(0.01, ge=0.0, le=0.5)
    """Gaussian depth noise, m"""
    odometry: OdometrySettings = Field(default_factory=OdometrySettings)
    limits: VelocityLimits = Field(default_factory=VelocityLimits)
    seed: int = Field(0, ge=0)
    """seeds depth noise and odometry drift"""
    contact_tolerance: float = Field(1e-3, ge=0.0, le=0.05)
    """clearance at or below which the robot is in contact, m"""
    command_timeout: float = Field(0.5, gt=0.0, le=10.0)
    """realtime: a command older than this is zero, s"""
    lockstep_timeout: float = Field(2.0, gt=0.0, le=60.0)
    """lockstep: wait this long for the command, then step"""
    max_time: float = Field(120.0, gt=0.0)
    """simulated time of the timeout end, s"""
    start_paused: bool = False
    """wait for SimControl resume before the first frame (experiments start the clock once every
    service is up and the goal is out)"""
