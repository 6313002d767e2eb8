"""The paper's findings, checked on the numbers of the experiment set (pure).

Each ``findings_N`` takes experiment N's numbers (as :mod:`services.runner.experiments`
measures them and writes them into experiments.json) and says, per claim of the paper,
whether it holds and what was measured.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass
from typing import Any

GAMMAS = (0.03, 0.1, 0.3, 1.0)
"""The gamma_bar sweep of experiment 2 (smaller is more conservative)."""


@dataclass(frozen=True)
class Finding:
    """One of the paper's claims, checked on an experiment's numbers."""

    experiment: int
    claim: str
    passed: bool
    detail: str


def _near(value: float, target: float, tol: float) -> bool:
    return abs(value - target) <= tol


def findings_1(f: dict[str, Any]) -> list[Finding]:
    """Experiment 1: the static drawer's regions shrink as E[v] rises.

    The static drawer's regions shrink as E[v] rises, to docs/math.md's contours (0.40 m /
    1.00 m at E[v] = 1); labelled likely-dynamic the unsafe region is 0.15 + lambda_s b /
    (lambda_c E[v]) while the cautious band keeps its width.
    """
    st, dy = f.get("static") or [], f.get("dynamic") or []
    if not st or not dy:
        return [Finding(1, "regions measured", False, "no region reach measured")]
    ev = dy[-1]["consistency"] or 0.0
    dyn_unsafe = 0.15 + 2.0 * 0.75 / (3.0 * ev) if ev > 0 else math.inf
    band = (st[-1]["cautious"] - st[-1]["unsafe"], dy[-1]["cautious"] - dy[-1]["unsafe"])
    c0, c1 = st[0]["consistency"] or 0.0, st[-1]["consistency"] or 0.0
    return [
        Finding(
            1,
            "the static drawer's E[v] rises above 0.95",
            c0 < c1 and c1 > 0.95,
            f"E[v] {c0:.2f} -> {c1:.2f}",
        ),
        Finding(
            1,
            "its cautious region shrinks",
            st[-1]["cautious"] < st[0]["cautious"],
            f"{st[0]['cautious']:.2f} -> {st[-1]['cautious']:.2f} m",
        ),
        Finding(
            1,
            "unsafe contour 0.40 m (+-0.05) from the face at E[v] = 1",
            _near(st[-1]["unsafe"], 0.40, 0.05),
            f"{st[-1]['unsafe']:.2f} m",
        ),
        Finding(
            1,
            "cautious contour 1.00 m (+-0.07)",
            _near(st[-1]["cautious"], 1.00, 0.07),
            f"{st[-1]['cautious']:.2f} m",
        ),
        Finding(
            1,
            "likely-dynamic: unsafe contour at 0.15 + 2 b / (3 E[v]) (+-0.05)",
            _near(dy[-1]["unsafe"], dyn_unsafe, 0.05),
            f"{dy[-1]['unsafe']:.2f} m against {dyn_unsafe:.2f} m",
        ),
        Finding(
            1,
            "the cautious band keeps its width (within 0.1 m)",
            abs(band[0] - band[1]) < 0.1,
            f"{band[0]:.2f} / {band[1]:.2f} m",
        ),
    ]


def findings_2(f: dict[str, Any]) -> list[Finding]:
    """Smaller gamma_bar is more conservative: never closer to the drawer."""
    clear = [f.get(str(g), {}).get("drawer") for g in GAMMAS]
    if any(c is None for c in clear):
        return [Finding(2, "clearances measured", False, f"clearances {clear}")]
    cs = [float(c) for c in clear if c is not None]
    monotone = all(a >= b - 0.01 for a, b in itertools.pairwise(cs))
    text = ", ".join(f"{c:.2f}" for c in cs)
    return [
        Finding(
            2, "clearance to the drawer never grows with gamma_bar (0.01 m slack)", monotone, text
        ),
        Finding(2, "gamma_bar 0.03 keeps further than 1.0", cs[0] > cs[-1], text),
    ]


def findings_3(f: dict[str, Any]) -> list[Finding]:
    """Experiment 3: the object-aware controller passes closer to the static drawer.

    The object-aware controller passes closer to the likely-static drawer; the naive one
    takes the middle; none collides.
    """
    aware, naive = f.get("semantic_cbf"), f.get("geometric_cbf")
    if (
        not aware
        or not naive
        or None in (aware["dynamic"], aware["static"], naive["dynamic"], naive["static"])
    ):
        return [Finding(3, "clearances measured", False, f"{f}")]
    return [
        Finding(
            3,
            "object-aware: 0.08 m further from the likely-dynamic drawer",
            aware["dynamic"] > aware["static"] + 0.08,
            f"{aware['dynamic']:.2f} / {aware['static']:.2f} m",
        ),
        Finding(
            3,
            "naive: the middle (within 0.05 m)",
            abs(naive["dynamic"] - naive["static"]) < 0.05,
            f"{naive['dynamic']:.2f} / {naive['static']:.2f} m",
        ),
        Finding(
            3,
            "no collision",
            all(c["collisions"] == 0 for c in f.values()),
            str({k: c["collisions"] for k, c in f.items()}),
        ),
    ]


def findings_4(f: dict[str, Any]) -> list[Finding]:
    """Experiment 4: the robot goes on past the shoved drawer without collision.

    The robot goes on past the shoved drawer without collision, turning aside; the
    drawer is removed and re-created at its new pose (on the local run when the planner
    is on, see :func:`experiment_4`).
    """
    dev = f.get("deviation", 0.0)
    out = [
        Finding(
            4,
            "goal reached without collision",
            bool(f.get("reached")) and f.get("collisions") == 0,
            f"reached {f.get('reached')}, collisions {f.get('collisions')}",
        ),
        Finding(4, "the robot turns aside by more than 0.15 m", dev > 0.15, f"{dev:.2f} m"),
    ]
    m, where = (f["local"], " (planner off)") if "local" in f else (f, "")
    err = m.get("recreated_error")
    if "local" in f:
        out.append(
            Finding(
                4,
                "goal reached without collision" + where,
                bool(m.get("reached")) and m.get("collisions") == 0,
                f"reached {m.get('reached')}, collisions {m.get('collisions')}",
            )
        )
    out += [
        Finding(
            4,
            "the drawer is re-created (two ids)" + where,
            len(m.get("ids", [])) >= 2,
            f"ids {m.get('ids')}",
        ),
        Finding(
            4,
            "re-created within 0.1 m of its new pose" + where,
            err is not None and err < 0.1,
            "-" if err is None else f"{err:.3f} m",
        ),
    ]
    return out


FINDINGS = (findings_1, findings_2, findings_3, findings_4)
