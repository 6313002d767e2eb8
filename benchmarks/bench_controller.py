"""Controller QP speed: build and solve times, and solver peers on identical QPs.

Run: `python -m benchmarks.bench_controller [--repeats N]`.

The QPs are the ones a closed loop really solves: MpcCbf drives a single integrator from
(-3, 0.05) to (3, 0) past a 0.5 m disk obstacle with the paper-shaped CBF (slope 3, bias
0.75, cutoff 1.8), and every step's operating point is recorded. For each horizon T the table
gives the median and p99 over those QPs of: building the QP (`build_qp`), ProxSuite dense as
the controller calls it (`solve_qp`, cold and warm-started from the previous step's plan),
ProxSuite sparse, OSQP and scipy SLSQP on the same H, g, A, b, C, l, u. Peers are given as
ratios to ProxSuite dense (cold), with their largest objective difference to it.
Sparse/OSQP matrices are converted to CSC outside the timed region (a sparse-native builder
would produce them directly); their setup is inside it, like ProxSuite dense's init.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable
from dataclasses import dataclass
from functools import partial
from typing import Any

import numpy as np
import osqp
import scipy.sparse as sp
from proxsuite import proxqp
from scipy.optimize import LinearConstraint, minimize

import services.controller.mpc as mpc_module
from benchmarks.common import Column, RatioRow, Table, median, percentile
from benchmarks.common import record as record_figure
from benchmarks.common import timed as timed_calls
from services.controller.barrier import DiskBarrier
from services.controller.config import ControllerSettings
from services.controller.errors import NoSolutionFoundError
from services.controller.mpc import MpcCbf
from services.controller.qp import QpProblem, QpWarmStart, build_qp, solve_qp

BARRIER = DiskBarrier(((0.0, 0.0),), (0.5,), slope=3.0, bias=0.75, cutoff=1.8)
START = np.array([-3.0, 0.05, 0.0])
GOAL = np.array([3.0, 0.0])
EPS = 1e-6  # absolute tolerance for every solver
TARGET_MS = 2.0  # build + solve median at T = 20


@dataclass
class Case:
    """One recorded operating point and the QP built from it."""

    x_t: np.ndarray
    x_ref: np.ndarray
    xbar: np.ndarray
    ubar: np.ndarray
    warm: QpWarmStart | None
    problem: QpProblem


def record(settings: ControllerSettings, steps: int = 80) -> tuple[list[Case], list[float]]:
    """Closed loop; capture every step's first (hard) QP and warm start, and step times.

    The QPs are the controller's own: the module's ``build_qp`` and the instance's
    ``_warm_start`` are wrapped for the recording, so nothing of the step is re-implemented.
    """
    mpc = MpcCbf(settings)
    cases: list[Case] = []
    step_ms: list[float] = []
    captured: list[tuple[QpProblem, QpWarmStart | None]] = []
    build = mpc_module.build_qp
    warm_start = mpc._warm_start

    def build_spy(*args: Any, **kwargs: Any) -> QpProblem:
        problem = build(*args, **kwargs)
        captured.append((problem, None))
        return problem

    def warm_spy(problem: QpProblem, shift: bool) -> QpWarmStart | None:
        warm = warm_start(problem, shift)
        if captured and captured[-1][0] is problem:
            captured[-1] = (problem, warm)
        return warm

    mpc_module.build_qp = build_spy  # type: ignore[assignment]
    mpc._warm_start = warm_spy  # type: ignore[method-assign]
    try:
        x = START.copy()
        for _ in range(steps):
            captured.clear()
            result = mpc.step(x, GOAL, BARRIER)
            step_ms.append(result.solve_ms)
            problem, warm = captured[0]
            cases.append(Case(x, problem.x_ref, problem.xbar, problem.ubar, warm, problem))
            x = x + settings.dt * result.u
            if np.linalg.norm(x[:2] - GOAL) < settings.goal_tolerance:
                break
    finally:
        mpc_module.build_qp = build
    return cases, step_ms


def dense_solvable(cases: list[Case], max_iter: int) -> list[Case]:
    """The cases ProxSuite dense solves cold within ``max_iter`` (every peer is compared
    with it, so a QP it fails has no reference)."""
    kept = []
    for c in cases:
        try:
            solve_qp(c.problem, max_iter=max_iter)
        except NoSolutionFoundError:
            continue
        kept.append(c)
    return kept


def timed(repeats: int, fn: Callable[..., object], *args: object, **kwargs: object) -> list[float]:
    """Wall times (ms) of `repeats` calls fn(*args, **kwargs)."""
    return timed_calls(partial(fn, *args, **kwargs), repeats).ms()


def proxsuite_sparse(p: QpProblem, mats: tuple[sp.csc_matrix, ...]) -> np.ndarray:
    H, A, C = mats
    qp = proxqp.sparse.QP(p.n_vars, p.A.shape[0], p.C.shape[0])
    qp.settings.eps_abs = EPS
    qp.settings.eps_rel = 0.0
    qp.settings.verbose = False
    qp.init(H, p.g, A, p.b, C, p.l, p.u)
    qp.solve()
    return np.array(qp.results.x)


def osqp_solve(p: QpProblem, mats: tuple[sp.csc_matrix, ...]) -> np.ndarray:
    P_upper, M = mats
    lo = np.concatenate([p.b, p.l])
    hi = np.concatenate([p.b, np.where(np.isinf(p.u), 1e30, p.u)])
    solver = osqp.OSQP()
    solver.setup(P_upper, p.g, M, lo, hi, verbose=False, eps_abs=EPS, eps_rel=0.0, polishing=True)
    return np.array(solver.solve().x)


def slsqp_solve(p: QpProblem) -> np.ndarray:
    finite = np.isfinite(p.u)
    res = minimize(
        lambda z: 0.5 * z @ (p.H @ z) + p.g @ z,
        np.zeros(p.n_vars),
        jac=lambda z: p.H @ z + p.g,
        method="SLSQP",
        constraints=[
            LinearConstraint(p.A, p.b, p.b),
            LinearConstraint(p.C, p.l, np.where(finite, p.u, np.inf)),
        ],
        options={"ftol": 1e-10, "maxiter": 500},
    )
    return np.asarray(res.x)


def stats(ms: list[float]) -> str:
    """'median p99' of a cell of the main table."""
    return f"{median(ms):7.3f} {percentile(ms, 99):7.3f}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3, help="timings per QP")
    parser.add_argument("--slsqp-cases", type=int, default=8, help="QPs given to SLSQP per T")
    args = parser.parse_args()

    print("controller QP benchmark (times in ms: median p99 over the recorded closed-loop QPs)")
    print(f"ProxSuite {proxqp.__name__}, OSQP {osqp.__version__}, eps_abs = {EPS:g}\n")
    table = Table(
        [
            Column("T", 3),
            Column("n", 4),
            Column("QPs", 4),
            *(
                Column(name, 15, sep=" | ")
                for name in ("build", "dense cold", "dense warm", "build+warm", "MpcCbf.step")
            ),
        ],
        rule=True,
    )
    peers_rows = []
    target_line = ""
    dropped: list[str] = []
    for T in (10, 20, 40):
        settings = ControllerSettings(horizon=T)
        recorded, step_ms = record(settings)
        r, it = args.repeats, settings.max_iter
        cases = dense_solvable(recorded, it)
        if len(cases) < len(recorded):
            dropped.append(f"T = {T}: {len(recorded) - len(cases)} of {len(recorded)}")
        build, cold, warm, total = [], [], [], []
        for c in cases:
            b_ms = timed(r, build_qp, c.x_t, c.x_ref, c.xbar, c.ubar, BARRIER, settings)
            c_ms = timed(r, solve_qp, c.problem, max_iter=it)
            w_ms = timed(r, solve_qp, c.problem, c.warm, max_iter=it)
            build += b_ms
            cold += c_ms
            warm += w_ms
            total += [b + w for b, w in zip(b_ms, w_ms, strict=True)]
        n = cases[0].problem.n_vars
        table.row(
            T, n, len(cases), stats(build), stats(cold), stats(warm), stats(total), stats(step_ms)
        )
        if T == 20:
            med = float(median(total))
            target = RatioRow("T=20", "build + solve (warm) median ms", med, "<", TARGET_MS)
            verdict = "meets" if target.passed else "MISSES"
            target_line = (
                f"T = 20: build + solve (warm, as in the loop) median {med:.3f} ms {verdict} the "
                f"{TARGET_MS:.0f} ms target; cold {median(build) + median(cold):.3f} ms"
            )

        # Peers on identical QPs.
        peer_ms: dict[str, list[float]] = {"sparse": [], "osqp": [], "slsqp": []}
        peer_err: dict[str, float] = {"sparse": 0.0, "osqp": 0.0, "slsqp": 0.0}
        for i, c in enumerate(cases):
            p = c.problem
            ref = solve_qp(p, max_iter=settings.max_iter).objective
            scale = max(1.0, abs(ref))
            ps = (sp.csc_matrix(p.H), sp.csc_matrix(p.A), sp.csc_matrix(p.C))
            po = (sp.triu(sp.csc_matrix(p.H), format="csc"), sp.csc_matrix(np.vstack([p.A, p.C])))
            peer_ms["sparse"] += timed(r, proxsuite_sparse, p, ps)
            peer_ms["osqp"] += timed(r, osqp_solve, p, po)
            for name, z in (("sparse", proxsuite_sparse(p, ps)), ("osqp", osqp_solve(p, po))):
                peer_err[name] = max(peer_err[name], abs(p.objective(z) - ref) / scale)
            if i < args.slsqp_cases:
                peer_ms["slsqp"] += timed(1, slsqp_solve, p)
                z = slsqp_solve(p)
                peer_err["slsqp"] = max(peer_err["slsqp"], abs(p.objective(z) - ref) / scale)
        dense_med = float(median(cold))
        peers_rows.append((T, dense_med, peer_ms, peer_err))

    print()
    print(target_line)
    if dropped:
        print(
            "QPs ProxSuite dense does not solve cold within max_iter (the controller's sparse "
            "backend solved them), left out of the tables: " + "; ".join(dropped)
        )
    print("\npeers on identical QPs: solve median (ms), ratio to ProxSuite dense cold,")
    print("largest relative objective difference to ProxSuite dense")
    peers = Table(
        [
            Column("T", 3),
            Column("dense", 8, ".3f", sep=" | "),
            *(Column(name, 26, sep=" | ") for name in ("ProxSuite sparse", "OSQP", "SLSQP")),
        ],
        rule=True,
    )
    for T, dense_med, peer_ms, peer_err in peers_rows:
        cells = []
        for name in ("sparse", "osqp", "slsqp"):
            med = float(median(peer_ms[name]))
            cells.append(f"{med:8.3f} x{med / dense_med:6.2f} {peer_err[name]:8.1e}")
        peers.row(T, dense_med, *cells)


def figure3(repeats: int) -> None:
    """Issue 16's figure 3: MpcCbf.step at T = 20 against each solver on the very QPs those
    steps solved, timed side by side (one step, then each solver on that step's QP, warm
    where the solver takes the controller's warm start)."""
    settings = ControllerSettings(horizon=20)
    cases, _ = record(settings)
    it = settings.max_iter
    times: dict[str, list[float]] = {
        k: [] for k in ("step", "dense", "sparse", "condensed", "osqp")
    }
    rounds: list[int] = []
    for _ in range(repeats):
        mpc = MpcCbf(settings)
        x = START.copy()
        for c in cases:
            t0 = time.perf_counter()
            result = mpc.step(c.x_t, GOAL, BARRIER)
            times["step"].append(time.perf_counter() - t0)
            rounds.append(result.rounds)
            p = c.problem
            for name in ("dense", "sparse", "condensed"):
                t0 = time.perf_counter()
                solve_qp(p, c.warm, max_iter=it, backend=name)  # type: ignore[arg-type]
                times[name].append(time.perf_counter() - t0)
            po = (sp.triu(sp.csc_matrix(p.H), format="csc"), sp.csc_matrix(np.vstack([p.A, p.C])))
            t0 = time.perf_counter()
            osqp_solve(p, po)
            times["osqp"].append(time.perf_counter() - t0)
        del x
    med = {k: median(v) for k, v in times.items()}
    fastest = min(("dense", "sparse", "condensed", "osqp"), key=lambda k: med[k])
    print(
        f"\nissue 16 figure 3: T = 20, {len(times['step'])} steps side by side with the "
        f"solvers on their QPs (rounds per step: {np.bincount(rounds).tolist()})"
    )
    for k in ("step", "dense", "sparse", "condensed", "osqp"):
        label = {
            "step": "MpcCbf.step (build, solve, rounds, accept)",
            "dense": "ProxSuite dense, warm (qp_backend=dense)",
            "sparse": "ProxSuite sparse, warm (the default backend)",
            "condensed": "ProxSuite dense on the condensed QP, warm",
            "osqp": "OSQP (matrices prepared outside)",
        }[k]
        print(
            f"  {label:<48} {1e3 * med[k]:8.3f} ms  x{med[k] / med[fastest]:5.2f}"
            + ("  (fastest)" if k == fastest else "")
        )
    record_figure(
        "3",
        med["step"] / med[fastest],
        f"step {1e3 * med['step']:.2f} ms, fastest {fastest} "
        f"{1e3 * med[fastest]:.2f} ms, dense {1e3 * med['dense']:.2f} ms",
    )


if __name__ == "__main__":
    main()
    figure3(3)
