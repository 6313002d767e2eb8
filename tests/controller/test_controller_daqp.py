"""The 'condensed_daqp' QP backend: DAQP on the condensed QP has the delta-variable optimum,
its multipliers satisfy the delta form's KKT conditions, its result depends only on the QP
(heap states, misaligned inputs, another process), and the controller drives with it."""

from __future__ import annotations

import hashlib
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy.sparse import csc_matrix

from services.controller.barrier import DiskBarrier, evaluate_barrier
from services.controller.condensed import condensed_pattern
from services.controller.config import ControllerSettings
from services.controller.mpc import MpcCbf, MpcStatus
from services.controller.qp import QpWarmStart
from services.controller.solve import constraint_violation, solve_qp
from services.foundation.arrays import FloatArray
from tests.controller.test_controller_qp import recorded_qps

ROOT = Path(__file__).resolve().parents[2]


def test_daqp_has_the_delta_variable_optimum_and_its_multipliers() -> None:
    """On the QPs a closed loop builds (hard, and the slack form of every sixth): DAQP's plan
    is the optimum that ProxSuite sparse reaches at a tight tolerance, feasible, and (z, y, w)
    mapped back satisfy the delta form's stationarity and complementarity."""
    problems = recorded_qps()
    assert len(problems) > 50
    for p in problems:
        ref = solve_qp(p, eps_abs=1e-9, max_iter=50_000, backend="sparse")
        got = solve_qp(p, eps_abs=1e-9, backend="condensed_daqp")
        assert got.status == "DAQP_OPTIMAL"
        # (the reference's own violations, ~1e-10, are paid at slack_linear = 1e4 per unit)
        assert abs(got.objective - ref.objective) <= 1e-5 * max(1.0, abs(ref.objective))
        np.testing.assert_allclose(got.inputs, ref.inputs, atol=1e-5)
        assert constraint_violation(p, got.z) < 1e-9
        stationarity = p.H @ got.z + p.g + p.A.T @ got.y + p.C.T @ got.w
        assert np.abs(stationarity).max() < 1e-8
        cz = p.C @ got.z
        lower, upper = np.minimum(got.w, 0.0), np.maximum(got.w, 0.0)
        assert np.abs(lower * (cz - p.l)).max() < 1e-8  # w < 0 only on active lower bounds
        finite = np.isfinite(p.u)
        assert np.abs(upper[finite] * (p.u[finite] - cz[finite])).max(initial=0.0) < 1e-8
        assert not np.any(upper[~finite])


@pytest.mark.parametrize("kind", ["cbf", "state"])
def test_dense_layout_places_the_sparse_patterns_entries(kind: str) -> None:
    """DAQP's dense H and safety block hold exactly the entries of ProxSuite sparse's CSC
    patterns (one structure, two layouts): with random values in every role, the dense H
    is the CSC upper triangle mirrored and the dense block is C's safety rows."""
    rng = np.random.default_rng(3)
    for T in (1, 2, 9, 20):
        for n_s in (0, T):
            p = condensed_pattern(T, kind, n_s)
            n_du, nv, n_in = 3 * T, 3 * T + n_s, 3 * T + T + n_s
            tail = rng.uniform(1.0, 2.0, n_du)
            h_data = np.zeros(p.h_indices.shape[0])
            h_data[: p.h_tail.shape[0]] = tail[p.h_tail]
            upper = csc_matrix((h_data, p.h_indices, p.h_indptr), shape=(nv, nv)).toarray()
            assert not np.any(np.tril(upper, -1))
            h_flat, h_tail = p.h_dense
            H = np.zeros((nv, nv))
            H.ravel()[h_flat] = tail[h_tail]
            np.testing.assert_array_equal(H, upper + np.triu(upper, 1).T)

            alpha, beta = rng.uniform(-2.0, -1.0, 2 * T), rng.uniform(1.0, 2.0, 2 * T)
            c_data = p.c_template.copy()
            c_data[p.c_alpha_pos] = alpha[p.c_alpha_src]
            c_data[p.c_beta_pos] = beta[p.c_beta_src]
            C = csc_matrix((c_data, p.c_indices, p.c_indptr), shape=(n_in, nv)).toarray()
            np.testing.assert_array_equal(C[:n_du], np.eye(n_du, nv))  # the input box
            np.testing.assert_array_equal(C[n_du + T :, n_du:], np.eye(n_s))  # s >= 0
            a_alpha, a_beta, a_slack = p.safety_block
            A = np.zeros((T, nv))
            A.ravel()[a_alpha] = alpha[p.c_alpha_src]
            A.ravel()[a_beta] = beta[p.c_beta_src]
            A.ravel()[a_slack] = 1.0
            np.testing.assert_array_equal(A, C[n_du : n_du + T])
            assert a_slack.shape == (n_s,)
            assert a_beta.shape == ((2 * T,) if kind == "cbf" else (0,))


def _misaligned(a: np.ndarray, offset: int) -> np.ndarray:
    """A copy of ``a`` whose data starts ``offset`` bytes into a fresh buffer."""
    buf = np.empty(a.nbytes + 64, dtype=np.uint8)
    view = buf[offset : offset + a.nbytes].view(a.dtype).reshape(a.shape)
    view[...] = a
    return view


def solution_digest(states: int = 1) -> list[str]:
    """SHA-256 of every recorded QP's DAQP solution (z, y, w), warm-started from the
    previous one, once per heap state: arrays of other sizes allocated (and kept) before
    each pass, the warm starts copied to buffers misaligned by 0-56 bytes."""
    problems = [p for p in recorded_qps() if p.n_slack == 0]
    held: list[np.ndarray] = []
    digests = []
    for state in range(states):
        rng = np.random.default_rng(state)
        held += [np.empty(int(rng.integers(1, 300_000))) for _ in range(state % 4 + 1)]
        h = hashlib.sha256()
        previous = None
        for p in problems:
            warm = None
            if previous is not None:
                off = 8 * (state % 8)
                warm = QpWarmStart(
                    _misaligned(np.zeros(p.n_vars), off),
                    _misaligned(previous.y, off),
                    _misaligned(previous.w, off),
                )
            previous = solve_qp(p, warm, backend="condensed_daqp")
            for a in (previous.z, previous.y, previous.w):
                h.update(np.ascontiguousarray(a).tobytes())
        digests.append(h.hexdigest())
    return digests


def test_daqp_result_depends_only_on_the_qp() -> None:
    """The way ProxSuite dense was found to differ (4 solutions over 6 heap states): here one
    history over 8 heap states in this process and in a fresh one."""
    here = solution_digest(states=8)
    assert len(set(here)) == 1
    code = "from tests.controller.test_controller_daqp import solution_digest as d; print(d()[0])"
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    out = subprocess.run(
        [sys.executable, "-c", code], cwd=ROOT, env=env, capture_output=True, text=True, check=True
    )
    assert out.stdout.strip() == here[0]


def _drive(settings: ControllerSettings) -> tuple[list[FloatArray], list[MpcStatus], float, float]:
    barrier = DiskBarrier(((0.0, 0.0),), (0.5,), slope=3.0, bias=0.75, cutoff=1.8)
    mpc, x = MpcCbf(settings), np.array([-3.0, 0.05, 0.0])
    commands, statuses, h_min = [], [], np.inf
    for _ in range(80):
        result = mpc.step(x, [3.0, 0.0], barrier)
        commands.append(result.u)
        statuses.append(result.status)
        x = x + settings.dt * result.u
        h_min = min(h_min, float(evaluate_barrier(barrier, x[None, :2])[0][0]))
    return commands, statuses, h_min, float(np.linalg.norm(x[:2] - [3.0, 0.0]))


def test_controller_drives_with_daqp_as_with_the_default() -> None:
    """Past a disk to the goal: safe, every step solved, the same commands on a second run,
    and close to the default backend's run (the same QPs up to the solver tolerance)."""
    daqp_run = _drive(ControllerSettings(qp_backend="condensed_daqp"))
    commands, statuses, h_min, left = daqp_run
    assert set(statuses) == {"ok"}
    assert h_min >= 0.0 and left < 0.05
    again = _drive(ControllerSettings(qp_backend="condensed_daqp"))
    assert all(a.tobytes() == b.tobytes() for a, b in zip(commands, again[0], strict=True))
    sparse_commands = _drive(ControllerSettings())[0]
    gaps = [float(np.abs(a - b).max()) for a, b in zip(commands, sparse_commands, strict=True)]
    # the first QP is the same one: the solvers' tolerance; later the runs drift apart a
    # little (each solve's tolerance moves the next pose, measured 4.4e-3 m/s at most)
    assert gaps[0] < 1e-4 and max(gaps) < 1e-2
