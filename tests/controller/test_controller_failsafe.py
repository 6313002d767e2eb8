"""The fail-safe gate and the controller settings' validation."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pydantic import ValidationError

from services.controller.config import ControllerSettings
from services.controller.errors import ControllerError
from services.controller.failsafe import GoalSpec, decide, goal_reached

S = ControllerSettings(pose_timeout=0.5, grid_timeout=3.0, goal_tolerance=0.1)
GOAL = GoalSpec(x=2.0, y=1.0)
POSE = np.array([0.0, 0.0, 0.0])


def test_fresh_inputs_and_a_far_goal_mean_solve() -> None:
    assert decide(10.0, 9.9, 8.0, GOAL, POSE, S) is None


@pytest.mark.parametrize(
    ("pose_stamp", "grid_stamp", "goal", "expected"),
    [
        (None, 9.0, GOAL, "stale_input"),  # no pose yet
        (9.49, 9.0, GOAL, "stale_input"),  # pose 0.51 s old > 0.5 s
        (9.5, 9.0, GOAL, None),  # exactly at the timeout is still fresh
        (9.9, None, GOAL, "no_map"),
        (9.9, 6.99, GOAL, "stale_map"),  # map data 3.01 s old > 3 s
        (9.9, 9.0, None, "no_goal"),
        (None, None, None, "stale_input"),  # pose first: without it nothing is known
        (9.9, None, None, "no_map"),  # map before goal
    ],
)
def test_decide_reasons(
    pose_stamp: float | None, grid_stamp: float | None, goal: GoalSpec | None, expected: str | None
) -> None:
    assert decide(10.0, pose_stamp, grid_stamp, goal, POSE, S) == expected


def test_missing_pose_array_is_stale() -> None:
    assert decide(10.0, 9.9, 9.0, GOAL, None, S) == "stale_input"


def test_a_grid_not_built_from_the_newest_library_is_a_stale_map() -> None:
    fresh = 9.9  # map data 0.1 s old: only the CBF's degraded reason stops the robot
    assert decide(10.0, 9.9, fresh, GOAL, POSE, S, map_degraded="library seq 4 rejected") == (
        "stale_map"
    )
    assert decide(10.0, 9.9, fresh, GOAL, POSE, S, map_degraded=None) is None
    # a stale pose is still named first: without a pose nothing else is known
    assert decide(10.0, 9.0, fresh, GOAL, POSE, S, map_degraded="x") == "stale_input"


def test_the_goal_is_reached_at_the_goal_not_at_the_rim_of_its_tolerance() -> None:
    # tolerance 0.1 m (the default of S), goal_settle_fraction 0.25: stop within 0.025 m
    assert S.goal_settle_fraction == 0.25
    assert decide(10.0, 9.9, 9.0, GOAL, np.array([2.02, 1.0, 0.0]), S) == "goal_reached"
    inside = np.array([2.09, 1.0, 0.0])  # inside the tolerance, 0.09 m away: keep converging
    assert goal_reached(inside, GOAL, S)
    assert decide(10.0, 9.9, 9.0, GOAL, inside, S) is None
    # once reached, it holds while the estimate stays inside the tolerance ...
    assert decide(10.0, 9.9, 9.0, GOAL, inside, S, goal_held=True) == "goal_reached"
    # ... and drives again once it leaves it
    outside = np.array([2.11, 1.0, 0.0])
    assert decide(10.0, 9.9, 9.0, GOAL, outside, S, goal_held=True) is None
    loose = GoalSpec(x=2.0, y=1.0, tolerance=0.3)  # the goal's own tolerance: 0.075 m
    assert decide(10.0, 9.9, 9.0, loose, np.array([2.07, 1.0, 0.0]), S) == "goal_reached"
    assert decide(10.0, 9.9, 9.0, loose, np.array([2.08, 1.0, 0.0]), S) is None


def test_goal_heading_must_match_when_given() -> None:
    g = GoalSpec(x=0.0, y=0.0, theta=math.pi)
    assert not goal_reached([0.0, 0.0, 0.0], g, S)
    assert goal_reached([0.0, 0.0, -math.pi + 0.2], g, S)  # 0.2 rad across the wrap
    assert not goal_reached([0.0, 0.0, -math.pi + 0.4], g, S)  # > 0.3 rad
    np.testing.assert_array_equal(g.as_array(), [0.0, 0.0, math.pi])
    np.testing.assert_array_equal(GOAL.as_array(), [2.0, 1.0])


def test_goal_spec_rejects_bad_values() -> None:
    with pytest.raises(ControllerError, match="x"):
        GoalSpec(x=math.nan, y=0.0)
    with pytest.raises(ControllerError, match="tolerance"):
        GoalSpec(x=0.0, y=0.0, tolerance=0.0)


def test_settings_defaults_are_the_issue_values() -> None:
    s = ControllerSettings()
    assert (s.horizon, s.dt, s.gamma_bar, s.controller) == (20, 0.2, 0.1, "cbf")
    assert s.u_max == (0.5, 0.5, 1.0)


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("gamma_bar", 0.0),
        ("gamma_bar", 1.5),
        ("horizon", 0),
        ("dt", -0.1),
        ("Q", (1.0, -1.0, 0.0)),
        ("R", (1.0, 0.0, 1.0)),
        ("u_max", (0.5, 0.5, math.inf)),
        ("controller", "mpc"),
        ("slack_tolerance", 2.0),
        ("no_such_field", 1),
    ],
)
def test_settings_reject_bad_values_naming_the_field(field: str, value: object) -> None:
    with pytest.raises(ValidationError, match=field):
        ControllerSettings.model_validate({field: value})
