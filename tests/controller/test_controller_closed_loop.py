"""Closed loop: MpcCbf driving a pure single integrator past an analytic disk obstacle."""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache
from typing import Literal

import numpy as np

from services.controller.barrier import DiskBarrier
from services.controller.config import ControllerSettings
from services.controller.mpc import MpcCbf

# Paper-shaped CBF around a 0.5 m disk at the origin: slope 3, bias 0.75, cutoff 1.8, so the
# zero contour is 0.75 m and the cutoff contour 1.35 m from the centre.
BARRIER = DiskBarrier(((0.0, 0.0),), (0.5,), slope=3.0, bias=0.75, cutoff=1.8)
START = (-3.0, 0.05, 0.0)  # just off the centre line, so the side to pass on is defined
GOAL = (3.0, 0.0)
TOLERANCE = 0.1  # m


@dataclass(frozen=True)
class Run:
    states: np.ndarray  # (N+1,3) visited poses
    h: np.ndarray  # (N+1,) barrier at the visited poses
    statuses: tuple[str, ...]
    reached: bool

    @property
    def clearance(self) -> float:
        """Minimum distance of the robot centre from the obstacle surface (m)."""
        return float(np.min(np.linalg.norm(self.states[:, :2], axis=1)) - 0.5)

    def x_at_lateral(self, offset: float) -> float:
        """x where the robot first leaves the band |y| <= offset (m)."""
        idx = int(np.argmax(np.abs(self.states[:, 1]) > offset))
        assert idx > 0
        return float(self.states[idx, 0])


@cache
def run(controller: Literal["cbf", "state"], gamma_bar: float, steps: int = 150) -> Run:
    settings = ControllerSettings(controller=controller, gamma_bar=gamma_bar)
    mpc = MpcCbf(settings)
    x = np.array(START)
    states, statuses = [x.copy()], []
    reached = False
    for _ in range(steps):
        result = mpc.step(x, GOAL, BARRIER)
        x = x + settings.dt * result.u  # the plant: x_{k+1} = x_k + dt u_k
        states.append(x.copy())
        statuses.append(result.status)
        if np.hypot(x[0] - GOAL[0], x[1] - GOAL[1]) <= TOLERANCE:
            reached = True
            break
    xs = np.array(states)
    h, _ = BARRIER.value_and_gradient(xs[:, :2])
    return Run(xs, h, tuple(statuses), reached)


def test_cbf_controller_reaches_the_goal_and_stays_safe() -> None:
    r = run("cbf", 0.1)
    assert r.reached
    assert len(r.statuses) < 80  # 6 m at 0.5 m/s is 60 steps
    assert np.min(r.h) >= 0.0
    assert set(r.statuses) == {"ok"}
    assert 0.2 < np.min(r.h) < 0.3  # measured 0.243


def test_smaller_gamma_keeps_more_clearance() -> None:
    runs = {g: run("cbf", g) for g in (0.05, 0.1, 0.2)}
    for r in runs.values():
        assert r.reached
        assert np.min(r.h) >= 0.0
    c = {g: r.clearance for g, r in runs.items()}
    # Measured: 0.480 m, 0.331 m, 0.260 m from the surface (zero contour at 0.25 m).
    assert c[0.05] > c[0.1] + 0.1
    assert c[0.1] > c[0.2] + 0.03
    assert c[0.2] > 0.25


def test_state_baseline_runs_to_the_boundary_and_turns_late() -> None:
    cbf, state = run("cbf", 0.1), run("state", 0.1)
    assert state.reached
    # Classic MPC: rides the zero contour (the constraint binds), never crosses it.
    assert -1e-5 <= np.min(state.h) < 0.01
    assert np.min(cbf.h) > 0.2
    # MPC-CBF leaves the centre line earlier (measured x = -1.8 m vs -1.1 m at |y| > 0.1 m).
    assert cbf.x_at_lateral(0.1) < state.x_at_lateral(0.1) - 0.4
    assert cbf.clearance > state.clearance + 0.05


def test_heading_follows_the_direction_of_travel() -> None:
    r = run("cbf", 0.1)
    v = np.diff(r.states[:, :2], axis=0)
    moving = np.linalg.norm(v, axis=1) > 0.05  # m per step
    travel = np.arctan2(v[moving, 1], v[moving, 0])
    heading = r.states[1:][moving, 2]
    error = np.abs(np.angle(np.exp(1j * (heading - travel))))
    # The camera looks where the robot goes, one step behind a sudden swerve (the reference is
    # the previous plan's direction): measured mean 0.073 rad, max 0.32 rad.
    assert np.mean(error) < 0.1
    assert np.max(error) < 0.4
    # Heading policy 'hold' keeps the camera on the start heading instead.
    hold = MpcCbf(ControllerSettings(heading_policy="hold"))
    x = np.array(START)
    for _ in range(40):
        x = x + 0.2 * hold.step(x, GOAL, BARRIER).u
    assert abs(x[2] - START[2]) < 1e-3
    assert x[0] > -1.0  # it still drives
