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

Then issue 16's figure 3 (`figure3`): each recorded step timed, then every solver on that
step's own QP, side by side, `--repeats` passes; and each solver's repeatability (how many
different solution histories it gives over heap states with misaligned inputs). Recorded
as "3" (step / fastest solver) and "3b" (step / fastest solver whose result depends only
on the QP, the peer a lockstep run can use).

BLAS runs on one thread (``OPENBLAS_NUM_THREADS=1`` unless set): the QPs are small, and on
this 2-core machine OpenBLAS's spinning worker threads after the condensed peer's matrix
products slowed whatever was timed next (measured: the condensed ProxSuite dense solve
4.9 -> 1.4 ms, the step's p99 17 -> 8 ms); the controller's own solvers use no threads.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # before numpy is imported: see above

import argparse
import hashlib
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from functools import partial
from typing import Any
from unittest.mock import patch

import numpy as np
import osqp
import scipy.sparse as sp
from proxsuite import proxqp
from scipy.optimize import LinearConstraint, minimize

from benchmarks.common import Column, RatioRow, Table, median, percentile
from benchmarks.common import record as record_figure
from benchmarks.common import timed as timed_calls
from services.controller.barrier import DiskBarrier
from services.controller.config import ControllerSettings
from services.controller.errors import NoSolutionFoundError
from services.controller.mpc import MpcCbf
from services.controller.qp import QpProblem, QpWarmStart, build_qp
from services.controller.solve import solve_qp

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
    warm_start = mpc._warm_start

    def build_spy(*args: Any, **kwargs: Any) -> QpProblem:
        problem = build_qp(*args, **kwargs)  # qp's own, not the patched name in mpc
        captured.append((problem, None))
        return problem

    def warm_spy(problem: QpProblem, shift: bool) -> QpWarmStart | None:
        warm = warm_start(problem, shift)
        if captured and captured[-1][0] is problem:
            captured[-1] = (problem, warm)
        return warm

    with (
        patch("services.controller.mpc.build_qp", build_spy),
        patch.object(mpc, "_warm_start", warm_spy),
    ):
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


def main() -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3, help="timings per QP; passes of figure 3")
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
    return args


SOLVERS = ("dense", "sparse", "condensed", "condensed_sparse", "condensed_daqp", "osqp")
LABELS = {
    "step": "MpcCbf.step (default backend: build, solve, rounds, accept)",
    "dense": "ProxSuite dense, warm (qp_backend=dense)",
    "sparse": "ProxSuite sparse, warm (qp_backend=sparse, the default)",
    "condensed": "condensed QP, ProxSuite dense, warm",
    "condensed_sparse": "condensed QP, ProxSuite sparse, warm",
    "condensed_daqp": "condensed QP, DAQP, warm (qp_backend=condensed_daqp)",
    "osqp": "OSQP, cold (matrices prepared outside)",
    "step_daqp": "MpcCbf.step with qp_backend=condensed_daqp",
}


def _osqp_mats(p: QpProblem) -> tuple[sp.csc_matrix, ...]:
    return (sp.triu(sp.csc_matrix(p.H), format="csc"), sp.csc_matrix(np.vstack([p.A, p.C])))


def _solve(name: str, c: Case, it: int, mats: tuple[sp.csc_matrix, ...]) -> np.ndarray:
    """One solver on the step's QP (warm where the solver takes the controller's warm start)."""
    if name == "osqp":
        return osqp_solve(c.problem, mats)
    try:
        return solve_qp(c.problem, c.warm, max_iter=it, backend=name).z  # type: ignore[arg-type]
    except NoSolutionFoundError as failure:
        return failure.solution.z


def _misaligned(a: np.ndarray, offset: int) -> np.ndarray:
    buf = np.empty(a.nbytes + 64, dtype=np.uint8)
    view = buf[offset : offset + a.nbytes].view(a.dtype).reshape(a.shape)
    view[...] = a
    return view


def histories(name: str, cases: list[Case], it: int, states: int) -> int:
    """How many different solution histories (all QPs' solutions, bit for bit) one solver
    gives over ``states`` heap states: before each pass arrays of other sizes are allocated
    and kept, and every input vector and warm start is copied to a buffer misaligned by a
    multiple of 8 bytes (how ProxSuite dense was found to be unrepeatable)."""
    held: list[np.ndarray] = []
    seen = set()
    for state in range(states):
        rng = np.random.default_rng(state)
        held += [np.empty(int(rng.integers(1, 300_000))) for _ in range(state % 4 + 1)]
        off = 8 * (state % 8)
        h = hashlib.sha256()
        for c in cases:
            p = c.problem
            moved = replace(
                p,
                g=_misaligned(p.g, off),
                b=_misaligned(p.b, off),
                l=_misaligned(p.l, off),
                u=_misaligned(p.u, off),
            )
            warm = None
            if c.warm is not None:
                w = c.warm
                warm = QpWarmStart(*(_misaligned(a, off) for a in (w.z, w.y, w.w)))
            mats = _osqp_mats(p) if name == "osqp" else ()
            h.update(_solve(name, replace(c, problem=moved, warm=warm), it, mats).tobytes())
        seen.add(h.hexdigest())
    return len(seen)


def figure3(repeats: int, states: int = 6) -> None:
    """Issue 16's figure 3: MpcCbf.step at T = 20 against each solver on the very QPs those
    steps solved, timed side by side (one step, then each solver on that step's QP, warm
    where the solver takes the controller's warm start), and each solver's repeatability.

    Recorded twice: "3" against the fastest solver, "3b" against the fastest one whose
    result depends only on the QP (one history over ``states`` heap states), the peer a
    lockstep run can use. Also timed: the step with qp_backend = condensed_daqp.
    """
    settings = ControllerSettings(horizon=20)
    daqp_settings = ControllerSettings(horizon=20, qp_backend="condensed_daqp")
    cases, _ = record(settings)
    it = settings.max_iter
    times: dict[str, list[float]] = {k: [] for k in ("step", *SOLVERS, "step_daqp")}
    rounds: list[int] = []
    osqp_mats = [_osqp_mats(c.problem) for c in cases]
    for _ in range(repeats):
        mpc, mpc_daqp = MpcCbf(settings), MpcCbf(daqp_settings)
        for c, mats in zip(cases, osqp_mats, strict=True):
            t0 = time.perf_counter()
            result = mpc.step(c.x_t, GOAL, BARRIER)
            times["step"].append(time.perf_counter() - t0)
            rounds.append(result.rounds)
            for name in SOLVERS:
                t0 = time.perf_counter()
                _solve(name, c, it, mats)
                times[name].append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            mpc_daqp.step(c.x_t, GOAL, BARRIER)
            times["step_daqp"].append(time.perf_counter() - t0)
    n_hist = {name: histories(name, cases, it, states) for name in SOLVERS}
    med = {k: median(v) for k, v in times.items()}
    p99 = {k: percentile(v, 99) for k, v in times.items()}
    fastest = min(SOLVERS, key=lambda k: med[k])
    repeatable = [k for k in SOLVERS if n_hist[k] == 1]
    peer = min(repeatable, key=lambda k: med[k]) if repeatable else None
    print(
        f"\nissue 16 figure 3: T = 20, {len(times['step'])} steps side by side with the "
        f"solvers on their QPs (rounds per step: {np.bincount(rounds).tolist()}); "
        f"histories: different solution histories over {states} heap states"
    )
    print(f"  {'':<62} {'median':>8} {'p99':>8}  {'/fastest':>8}  histories")
    for k in ("step", *SOLVERS, "step_daqp"):
        mark = " (fastest)" if k == fastest else ""
        mark += " (fastest repeatable)" if k == peer else ""
        hist = f"{n_hist[k]:9d}" if k in n_hist else " " * 9
        print(
            f"  {LABELS[k]:<62} {1e3 * med[k]:8.3f} {1e3 * p99[k]:8.3f}  "
            f"x{med[k] / med[fastest]:7.2f}  {hist}{mark}"
        )
    print(
        f"  step / fastest ({fastest}): {med['step'] / med[fastest]:.2f}; step / fastest "
        f"repeatable ({peer}): "
        + (f"{med['step'] / med[peer]:.2f}" if peer else "none repeatable")
        + f"; step / its own solve (sparse): {med['step'] / med['sparse']:.2f}"
        + f"; with qp_backend=condensed_daqp, step / DAQP: "
        f"{med['step_daqp'] / med['condensed_daqp']:.2f}"
    )
    detail = (
        f"step {1e3 * med['step']:.2f} ms (sparse), fastest {fastest} "
        f"{1e3 * med[fastest]:.2f} ms (histories {n_hist[fastest]}/{states}); "
        f"sparse {1e3 * med['sparse']:.2f} ms = {med['step'] / med['sparse']:.2f}x"
    )
    record_figure("3", med["step"] / med[fastest], detail)
    if peer is not None:
        record_figure(
            "3b",
            med["step"] / med[peer],
            f"step {1e3 * med['step']:.2f} ms (sparse), fastest repeatable {peer} "
            f"{1e3 * med[peer]:.2f} ms; step with condensed_daqp {1e3 * med['step_daqp']:.2f}"
            f" ms = {med['step_daqp'] / med['condensed_daqp']:.2f}x DAQP",
        )


if __name__ == "__main__":
    figure3(main().repeats)
