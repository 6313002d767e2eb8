"""Heading policy of the MPC: where the camera of the omni base looks.

Heading policy (the omni base drives in any direction, the camera looks along +x of the base):
theta does not enter h, so the heading is a pure tracking task inside the same QP. The
reference heading of stage k is, by default ('travel'), the direction of the planned velocity
of stage k in the previous plan, so the camera looks where the robot is about to go, including
while it turns aside around an obstacle; with no previous plan or a planned speed below
`heading_min_speed` it is the bearing to the goal. Within `heading_goal_radius` of the goal the
goal heading takes over when the goal has one (else the last heading from outside is kept).
References are unwrapped next to the current heading, so the robot never turns the long way.
"""

from __future__ import annotations

import numpy as np

from services.controller.config import ControllerSettings
from services.foundation.arrays import FloatArray


def heading_reference(
    s: ControllerSettings,
    x: FloatArray,
    xbar: FloatArray,
    ubar: FloatArray,
    goal: FloatArray,
    aim: FloatArray | None = None,
) -> FloatArray:
    """Reference heading per stage (T+1,) (rad), unwrapped next to the current heading x[2].

    x (3,) current pose; xbar (T+1,3), ubar (T,3) the operating trajectory (world frame);
    goal [x, y] or [x, y, theta]; the bearing is toward ``aim`` [x, y] (the goal unless
    given).
    """
    to_goal = goal[:2] - xbar[:, :2]
    to_aim = to_goal if aim is None else aim[:2] - xbar[:, :2]
    bearing = np.arctan2(to_aim[:, 1], to_aim[:, 0])
    if s.heading_policy == "hold":
        target = np.full(xbar.shape[0], x[2])
    elif s.heading_policy == "bearing":
        target = bearing
    else:
        v = np.empty((xbar.shape[0], 2))
        v[:-1] = ubar[:, :2]
        v[-1] = ubar[-1, :2]
        travel = np.arctan2(v[:, 1], v[:, 0])
        target = np.where(_norm2(v) >= s.heading_min_speed, travel, bearing)
    near = _norm2(to_goal) <= s.heading_goal_radius
    if goal.shape == (3,):
        target = np.where(near, goal[2], target)
    else:
        # No goal heading: stages near the goal keep the last reference from outside
        # (the current heading if the robot is already there).
        values = np.concatenate([[x[2]], target])
        keep = np.concatenate([[True], ~near])
        last = np.maximum.accumulate(np.where(keep, np.arange(values.size), 0))
        target = values[last][1:]
    return unwrap_towards(float(x[2]), target)


_PERIOD = 2.0 * np.pi


def _norm2(v: FloatArray) -> FloatArray:
    """Row norms of v (N,2): np.linalg.norm(v, axis=1), the same bits, without its set-up."""
    out: FloatArray = np.sqrt(v[:, 0] * v[:, 0] + v[:, 1] * v[:, 1])
    return out


def unwrap_towards(theta: float, target: FloatArray) -> FloatArray:
    """Target angles unwrapped, each within pi of the one before, from theta.

    Each target angle shifted by a multiple of 2 pi to lie within pi of the previous one,
    starting from theta.
    """
    # np.unwrap(np.concatenate([[theta], target]))[1:], its steps inlined (same bits,
    # a quarter of the heading's time went into np.unwrap's generic set-up)
    if target.size == 0:
        return target.copy()
    dd = np.empty(target.shape[0])
    dd[0] = target[0] - theta
    np.subtract(target[1:], target[:-1], out=dd[1:])
    ddmod = np.mod(dd + np.pi, _PERIOD) - np.pi
    np.copyto(ddmod, np.pi, where=(ddmod == -np.pi) & (dd > 0))
    correction = ddmod - dd
    np.copyto(correction, 0.0, where=np.abs(dd) < np.pi)
    out: FloatArray = target + np.cumsum(correction)
    return out
