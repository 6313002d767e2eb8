"""Inside an unsafe region and after an infeasible hard QP: recovery, standstill restart,
the first-step check on the barrier itself (services/controller/recovery.py, mpc.py)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import pytest
from pydantic import ValidationError

import services.controller.mpc as mpc_module
from services.controller.barrier import DiskBarrier
from services.controller.config import ControllerSettings
from services.controller.mpc import MpcCbf
from services.controller.qp import QpProblem, QpSolution, QpWarmStart
from services.controller.recovery import first_step_scale, recovery_command
from services.controller.solve import solve_qp


@dataclass(frozen=True)
class FlatCoreDisk:
    """A disk obstacle shaped like the CBF grid's: h = slope (d - r) - bias outside the disk,
    clipped to [-bias, cutoff], so h = -bias and grad h = 0 all over its inside."""

    centre: tuple[float, float]
    radius: float
    slope: float = 3.0
    bias: float = 0.75
    cutoff: float = 1.8

    def value_and_gradient(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        d = np.asarray(xy, dtype=np.float64) - np.asarray(self.centre)
        dist = np.linalg.norm(d, axis=1)
        raw = self.slope * (dist - self.radius) - self.bias
        h = np.clip(raw, -self.bias, self.cutoff)
        grad = self.slope * d / np.maximum(dist, 1e-12)[:, None]
        grad[(raw <= -self.bias) | (raw >= self.cutoff)] = 0.0
        return h, grad


DISK = DiskBarrier(((0.0, 0.0),), (0.5,), slope=3.0, bias=1.5, cutoff=1.8)
"""Unsafe (h < 0) up to 0.5 m from the surface, i.e. for 0.5 < |p| < 1.0 and inside."""


def test_recovery_backs_out_along_the_gradient_and_h_never_drops() -> None:
    s = ControllerSettings()
    mpc = MpcCbf(s)
    x = np.array([0.70, 0.10, 0.0])  # h = 3 (0.707 - 0.5) - 1.5 = -0.88
    goal = [-3.0, 0.0]  # on the far side: the goal pulls the robot through the disk
    hs, statuses = [], []
    for _ in range(25):
        r = mpc.step(x, goal, DISK)
        h0, grad = DISK.value_and_gradient(x[None, :2])
        hs.append(float(h0[0]))
        statuses.append(r.status)
        if r.status == "recover":
            assert float(grad[0] @ r.u[:2]) > 0.0  # out along grad h
            assert np.hypot(r.u[0], r.u[1]) <= s.recovery_speed + 1e-12
            assert r.u[2] == 0.0
        x = x + s.dt * r.u
    inside = [i for i, st in enumerate(statuses) if st == "recover"]
    assert inside == list(range(len(inside))) and len(inside) >= 3  # from the start, then out
    assert hs[0] == pytest.approx(-0.879, abs=1e-3)
    assert np.all(np.diff(hs[: len(inside) + 1]) > 0.0)  # h grows every recovery step
    # radial ascent: each step gains slope * dt * speed = 0.12 of h
    np.testing.assert_allclose(np.diff(hs[: len(inside)]), 3.0 * 0.2 * 0.2, atol=1e-9)
    assert min(hs[len(inside) :]) >= 0.0  # once out, the MPC keeps it out


def test_recovery_halves_its_step_at_a_ridge_between_two_objects() -> None:
    # Disks at x = +-0.6: at (0.01, 0) the nearest is the right one, grad h = -3 x. A full
    # step (0.04 m) crosses the ridge x = 0 into the left disk's region and loses h.
    two = DiskBarrier(((0.6, 0.0), (-0.6, 0.0)), (0.3, 0.3), slope=3.0, bias=1.5)
    s = ControllerSettings()
    rec = recovery_command(np.array([0.01, 0.0, 0.0]), two, s)
    assert rec.kind == "ascent" and rec.halvings == 2
    np.testing.assert_allclose(rec.u, [-0.05, 0.0, 0.0], atol=1e-12)
    assert rec.h0 == pytest.approx(-0.63) and rec.h1 == pytest.approx(-0.60)


def test_recovery_brakes_on_the_flat_inside_of_an_object() -> None:
    s = ControllerSettings()
    core = FlatCoreDisk((0.0, 0.0), 0.5)
    r = MpcCbf(s).step([0.1, 0.2, 0.0], [3.0, 0.0], core)
    assert r.status == "recover" and r.qp_status == "recover: flat"
    np.testing.assert_array_equal(r.u, np.zeros(3))
    np.testing.assert_allclose(r.h, -0.75)


def test_recovery_speed_fits_the_input_box() -> None:
    s = ControllerSettings(recovery_speed=0.6, u_max=(0.5, 0.2, 1.0))
    barrier = DiskBarrier(((0.0, 0.0),), (0.5,), slope=3.0, bias=1.5)
    rec = recovery_command(np.array([0.5, 0.5, 0.0]), barrier, s)  # grad along (1, 1)
    np.testing.assert_allclose(rec.u, [0.2, 0.2, 0.0], atol=1e-12)


def test_first_step_scale_keeps_the_row_on_the_barrier() -> None:
    s = ControllerSettings(gamma_bar=0.1)
    barrier = DiskBarrier(((0.0, 0.0),), (0.5,), slope=3.0, bias=0.75)
    x = np.array([-1.5, 0.0, 0.0])  # h = 3 * 1.0 - 0.75 = 2.25
    u = np.array([0.5, 0.0, 0.0])  # full step loses 0.3 > gamma h = 0.225
    scale, h1 = first_step_scale(x, u, 2.25, barrier, s)
    assert scale == pytest.approx(0.75)  # 0.75 * 0.1 m * 3 = 0.225
    assert h1 >= 0.9 * 2.25 - 1e-12
    classic = ControllerSettings(controller="state")
    assert first_step_scale(x, u, 2.25, barrier, classic)[0] == 1.0  # h(x_1) >= 0 is enough


def test_plan_through_a_new_object_restarts_from_standstill_within_the_dcbf() -> None:
    # The robot drives at full speed along +x in free space; then an object is mapped ahead.
    # The shifted plan runs through its flat inside, where no input meets the rows: the hard
    # QP about it is infeasible. The controller replans from standstill and its command keeps
    # the DCBF on the barrier itself (the slack QP about the old plan drove on at 0.5 m/s).
    s = ControllerSettings(gamma_bar=0.1)
    mpc = MpcCbf(s)
    far = DiskBarrier(((9.0, 9.0),), (0.5,))
    x = np.array([0.0, 0.0, 0.0])
    for _ in range(3):
        r = mpc.step(x, [6.0, 0.0], far)
        assert r.u[0] == pytest.approx(0.5, abs=1e-6)
        x = x + s.dt * r.u
    core = FlatCoreDisk((1.3 + x[0] - 0.3, 0.0), 0.4)
    h0 = float(core.value_and_gradient(x[None, :2])[0][0])
    assert h0 == pytest.approx(1.05, abs=1e-6)
    r = mpc.step(x, [6.0, 0.0], core)
    assert r.status in ("ok", "slack")
    assert r.slack_retries >= 1 and r.rounds == 2 + s.cold_start_passes
    h1 = float(core.value_and_gradient((x[:2] + s.dt * r.u[:2])[None, :])[0][0])
    assert h1 >= (1.0 - s.gamma_bar) * h0 - 1e-9
    assert r.h[1] == pytest.approx(h1)


def test_slack_qp_only_after_the_standstill_hard_qp_fails(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    real = solve_qp

    def hard_qps_fail(problem: QpProblem, warm: QpWarmStart | None = None, **kw: Any) -> QpSolution:
        if problem.n_slack == 0:
            return real(problem, warm, max_iter=1)  # raises NoSolutionFoundError
        return real(problem, warm, **kw)

    monkeypatch.setattr(mpc_module, "solve_qp", hard_qps_fail)
    # dense: its slack QP's optimum crosses DISK with slack above the tolerance (sparse's,
    # within its eps_abs, keeps the slack under it and reports "ok")
    s = ControllerSettings(qp_backend="dense")
    r = MpcCbf(s).step([-3.0, 0.05, 0.0], [3.0, 0.0], DISK)
    assert r.status == "slack" and r.max_slack > s.slack_tolerance  # the plan crosses DISK
    assert r.slack_retries == r.rounds == 1 + s.cold_start_passes
    assert r.u[0] == pytest.approx(0.5, abs=1e-6)  # the first step is far from the disk
    assert r.h[1] >= (1.0 - s.gamma_bar) * r.h[0]


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("recovery_speed", 0.0),
        ("recovery_min_gradient", -1.0),
        ("recovery_backtracks", -1),
        ("first_step_check", "never"),
    ],
)
def test_bad_recovery_settings_are_refused_by_name(field: str, value: object) -> None:
    with pytest.raises(ValidationError, match=field):
        ControllerSettings.model_validate({field: value})
