"""Why the command answering a pose is a stop: the fail-safe checks on what is held.

`services.controller.failsafe.decide` orders the checks of the pose, the map and the
goal; this adds what only the node knows: the age of the map *data* of the grid held
(`ReceivedGrid.map_age`) and, in lockstep, whether that grid is of the pose's frame.
"""

from __future__ import annotations

from schemas.messages import PoseEstimate
from services.controller.config import ControllerSettings
from services.controller.failsafe import GoalSpec, StopReason, decide
from services.controller.inputs import ReceivedGrid
from services.foundation.arrays import FloatArray


def stop_reason(
    pose: PoseEstimate,
    x: FloatArray,
    grid: ReceivedGrid | None,
    goal: GoalSpec | None,
    settings: ControllerSettings,
    now: float,
    goal_held: bool,
) -> tuple[StopReason | None, float]:
    """Why the command for ``pose`` (state ``x`` (3,), world frame) stops, and map age.

    Returns the stop reason (None: solve the MPC) and the age of the map data, s (0.0
    without a grid). ``now``: monotonic wall time, s; ``goal_held``: the goal was reached
    and the pose stayed inside its tolerance since.
    """
    map_stamp = None
    age = 0.0
    if grid is not None:
        age = grid.map_age(pose, now)
        map_stamp = now - age
    # The pose being answered is fresh (pose staleness is the timer's business).
    reason = decide(
        now,
        now,
        map_stamp,
        goal,
        x,
        settings,
        map_degraded=None if grid is None else grid.msg.degraded,
        goal_held=goal_held,
    )
    if (
        reason is None
        and settings.clock == "lockstep"
        and grid is not None
        and grid.msg.frame_seq < pose.frame_seq
    ):
        reason = "stale_input"  # this frame's grid did not come within grid_wait
    return reason, age
