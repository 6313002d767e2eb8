"""MpcCbf step by step: result shapes, warm start, goal changes, slack and fallback."""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import pytest

from services.controller.barrier import Barrier, DiskBarrier
from services.controller.config import ControllerSettings
from services.controller.errors import ControllerError
from services.controller.mpc import MpcCbf

LinearFactory = Callable[[tuple[float, float], float], Barrier]

DISK = DiskBarrier(((0.0, 0.0),), (0.5,), slope=3.0, bias=0.75, cutoff=1.8)


def test_result_shapes_and_first_input() -> None:
    s = ControllerSettings()
    r = MpcCbf(s).step([-3.0, 0.05, 0.0], [3.0, 0.0], DISK)
    assert r.status == "ok"
    assert r.states.shape == (21, 3) and r.inputs.shape == (20, 3) and r.h.shape == (21,)
    np.testing.assert_array_equal(r.u, r.inputs[0])
    np.testing.assert_allclose(r.states[0], [-3.0, 0.05, 0.0], atol=1e-12)
    np.testing.assert_allclose(r.states[1:], r.states[:-1] + 0.2 * r.inputs, atol=1e-12)
    assert r.h[0] == pytest.approx(1.8)  # beyond the cutoff contour
    assert r.u[0] == pytest.approx(0.5, abs=1e-6)  # full speed towards the goal
    assert r.max_slack == 0.0 and r.iterations > 0 and r.solve_ms > 0.0


def test_new_goal_replans_from_scratch_without_a_restart() -> None:
    s = ControllerSettings()
    x = np.array([-2.0, 0.05, 0.0])
    mpc = MpcCbf(s)
    for _ in range(3):
        x = x + 0.2 * mpc.step(x, [3.0, 0.0], DISK).u
    switched = mpc.step(x, [-3.0, 2.0], DISK)
    fresh = MpcCbf(s).step(x, [-3.0, 2.0], DISK)
    np.testing.assert_allclose(switched.u, fresh.u, atol=1e-9)
    assert switched.u[0] < 0.0  # heading back towards the new goal


def test_heading_turns_the_short_way_round() -> None:
    # Facing theta = 3.0 rad, goal at bearing -3.0 rad: the short turn is +0.28 rad through pi.
    goal = [2.0 * math.cos(-3.0), 2.0 * math.sin(-3.0)]
    r = MpcCbf(ControllerSettings()).step([0.0, 0.0, 3.0], goal, DiskBarrier(((9.0, 9.0),), (0.5,)))
    assert r.u[2] > 0.0
    assert np.max(r.states[:, 2]) == pytest.approx(3.0 + (2 * math.pi - 6.0), abs=0.02)


def test_goal_heading_is_tracked_near_the_goal() -> None:
    mpc = MpcCbf(ControllerSettings())
    x = np.array([0.0, 0.0, 0.0])
    far = DiskBarrier(((9.0, 9.0),), (0.5,))
    for _ in range(30):
        x = x + 0.2 * mpc.step(x, [0.3, 0.0, 1.5], far).u
    assert x[2] == pytest.approx(1.5, abs=0.05)
    assert np.hypot(x[0] - 0.3, x[1]) < 0.05


def test_inside_the_unsafe_region_it_recovers_instead_of_pursuing_the_goal(
    linear_barrier: LinearFactory,
) -> None:
    # h = x - 10 at x = 5: h = -5. The goal lies deeper inside; the command backs out along
    # grad h = +x at the recovery speed, and h grows every step.
    barrier = linear_barrier((1.0, 0.0), -10.0)
    s = ControllerSettings()
    mpc = MpcCbf(s)
    x = np.array([5.0, 0.0, 0.3])
    hs = [x[0] - 10.0]
    for _ in range(5):
        r = mpc.step(x, [0.0, 0.0], barrier)
        assert r.status == "recover" and r.qp_status == "recover: ascent"
        np.testing.assert_allclose(r.u, [s.recovery_speed, 0.0, 0.0], atol=1e-12)
        assert r.rounds == 0 and r.iterations == 0 and r.max_slack == 0.0
        np.testing.assert_allclose(r.inputs[1:], 0.0)  # one step, then the next decision
        assert r.h[1] == pytest.approx(r.h[0] + 0.2 * s.recovery_speed)
        x = x + 0.2 * r.u
        hs.append(x[0] - 10.0)
    np.testing.assert_allclose(np.diff(hs), 0.2 * s.recovery_speed)


def test_solver_failure_brakes(linear_barrier: LinearFactory) -> None:
    # h = x + 10 at x = 5 (h = 15 > 0): one iteration solves nothing, hard or slack.
    barrier = linear_barrier((1.0, 0.0), 10.0)
    mpc = MpcCbf(ControllerSettings(max_iter=1))
    x = np.array([5.0, 1.0, 0.5])
    r = mpc.step(x, [0.0, 0.0], barrier)
    assert r.status == "fallback"
    np.testing.assert_array_equal(r.u, np.zeros(3))
    np.testing.assert_array_equal(r.states, np.tile(x, (21, 1)))
    np.testing.assert_allclose(r.h, np.full(21, 15.0))  # braking keeps h where it is
    assert r.qp_status == "PROXQP_MAX_ITER_REACHED"
    assert r.slack_retries == 1  # the standstill hard QP, then its slack QP


def test_broken_barrier_brakes_and_the_next_good_one_recovers(
    linear_barrier: LinearFactory,
) -> None:
    mpc = MpcCbf(ControllerSettings())
    x = np.array([-2.0, 0.05, 0.0])
    r = mpc.step(x, [3.0, 0.0], linear_barrier((np.nan, 0.0), 1.0))
    assert r.status == "fallback"
    assert r.qp_status.startswith("build: barrier h is not finite")
    np.testing.assert_array_equal(r.u, np.zeros(3))
    assert np.all(np.isnan(r.h))
    again = mpc.step(x, [3.0, 0.0], DISK)
    assert again.status == "ok"
    assert again.u[0] == pytest.approx(0.5, abs=1e-6)


def test_step_rejects_bad_pose_and_goal() -> None:
    mpc = MpcCbf(ControllerSettings())
    with pytest.raises(ControllerError, match="x_t"):
        mpc.step([0.0, 0.0], [1.0, 0.0], DISK)
    with pytest.raises(ControllerError, match="goal"):
        mpc.step([0.0, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0], DISK)
    with pytest.raises(ControllerError, match="goal"):
        mpc.step([0.0, 0.0, 0.0], [np.inf, 0.0], DISK)


def test_rounds_and_slack_retries_are_counted(linear_barrier: LinearFactory) -> None:
    s = ControllerSettings()
    mpc = MpcCbf(s)
    far = DiskBarrier(((9.0, 9.0),), (0.5,))
    x = np.array([0.0, 0.0, 0.0])
    first = mpc.step(x, [2.0, 0.0], far)
    assert (first.rounds, first.slack_retries) == (1 + s.cold_start_passes, 0)
    second = mpc.step(x + 0.2 * first.u, [2.0, 0.0], far)
    assert (second.rounds, second.slack_retries) == (1, 0)


def test_heading_travel_policy_takes_a_planned_speed_at_the_threshold_as_travel() -> None:
    """A stage whose planned speed equals ``heading_min_speed`` looks along its velocity; a
    stage just below it looks at the goal (the rule is ``speed >= heading_min_speed``)."""
    from services.controller.heading import heading_reference

    v = np.array([0.3, 0.4])
    speed = float(np.sqrt(v[0] * v[0] + v[1] * v[1]))
    s = ControllerSettings(heading_min_speed=speed, heading_goal_radius=0.1)
    below = v * np.nextafter(speed, 0.0) / speed
    assert float(np.sqrt(below[0] * below[0] + below[1] * below[1])) < speed
    ubar = np.array([[v[0], v[1], 0.0], [below[0], below[1], 0.0]])
    xbar = np.zeros((3, 3))
    goal = np.array([0.0, 5.0])  # bearing pi/2 from every stage
    ref = heading_reference(s, np.zeros(3), xbar, ubar, goal)
    travel = math.atan2(v[1], v[0])
    np.testing.assert_allclose(ref, [travel, math.pi / 2, math.pi / 2], atol=1e-12)
