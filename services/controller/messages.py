"""The controller's wire messages: a command for a pose, the plan of a solved step."""

from __future__ import annotations

import numpy as np

from schemas.messages import CommandStatus, Plan, PoseEstimate, VelocityCommand
from services.controller.config import ControllerSettings
from services.controller.mpc import MpcResult
from services.foundation.arrays import FloatArray


def command_message(
    pose: PoseEstimate | None,
    u: FloatArray,
    status: CommandStatus,
    solve_ms: float,
    h: float | None,
    grid_seq: int,
) -> VelocityCommand:
    """The VelocityCommand/1 answering ``pose`` (None: before the first pose).

    u: (3,) [vx, vy, omega], body frame, m/s and rad/s. The header carries the pose's
    ``stamp`` and ``frame_seq`` (0.0 and -1 without a pose); ``grid_seq`` is the used
    grid's seq (-1: none).
    """
    return VelocityCommand(
        stamp=0.0 if pose is None else pose.stamp,
        frame_seq=-1 if pose is None else pose.frame_seq,
        vx=float(u[0]),
        vy=float(u[1]),
        omega=float(u[2]),
        status=status,
        solve_ms=max(float(solve_ms), 0.0),
        h=h,
        pose_seq=-1 if pose is None else pose.seq,
        grid_seq=grid_seq,
    )


def plan_message(pose: PoseEstimate, result: MpcResult, settings: ControllerSettings) -> Plan:
    """The Plan/1 of the MPC step that answered ``pose`` (states, inputs, h over T)."""
    return Plan(
        stamp=pose.stamp,
        frame_seq=pose.frame_seq,
        states=np.ascontiguousarray(result.states, dtype=np.float64),
        inputs=np.ascontiguousarray(result.inputs, dtype=np.float64),
        h=np.ascontiguousarray(result.h, dtype=np.float64),
        dt=settings.dt,
        gamma=settings.gamma_bar,
        controller=settings.controller,
    )
