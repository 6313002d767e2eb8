"""summary.json of an evaluation, computed from its rows (pure)."""

from __future__ import annotations

import math
from collections.abc import Iterable
from itertools import combinations
from statistics import median
from typing import Any

from services.runner.evaluation.episodes import END_REASONS, FALLBACK_STEPS, PATH_MEASURES
from services.runner.evaluation.stats import (
    bootstrap_mean,
    mcnemar,
    paired_difference,
    wilson,
)

Row = dict[str, Any]
MEANS = (*PATH_MEASURES, "score", *FALLBACK_STEPS)


def number(v: Any) -> float | None:
    """A row's value as a finite float; None for a missing, empty or non-finite one."""
    if v is None or v == "":
        return None
    x = float(v)
    return x if math.isfinite(x) else None


def _success(r: Row) -> bool:
    return r.get("end_reason") == "goal_reached"


def stuck_or_infeasible(r: Row) -> bool:
    """The paper's classic-MPC failure: stuck, out of time or QP infeasible.

    The paper's classic-MPC failure: stuck (or out of time) or its QP infeasible
    (the braking fallback ran at least once).
    """
    return r.get("end_reason") in ("stuck", "timeout") or (number(r.get("fallback_steps")) or 0) > 0


def group_stats(rows: list[Row]) -> dict[str, Any]:
    """Rates (with Wilson intervals) and means of the episodes ``rows`` of one group."""
    n = len(rows)
    rates = {
        reason: wilson(sum(1 for r in rows if r.get("end_reason") == reason), n)
        for reason in END_REASONS
    }
    rates["success"] = rates["goal_reached"]
    rates["stuck_or_infeasible"] = wilson(sum(1 for r in rows if stuck_or_infeasible(r)), n)
    means: dict[str, Any] = {}
    for key in MEANS:
        vals = [number(r.get(key)) for r in rows]
        if key in ("time_to_goal", "path_efficiency"):
            vals = [v for v, r in zip(vals, rows, strict=True) if _success(r)]
        means[key] = bootstrap_mean([v for v in vals if v is not None])
    return {"episodes": n, "rates": rates, "means": means}


def _by(rows: Iterable[Row], *keys: str) -> dict[tuple[str, ...], list[Row]]:
    out: dict[tuple[str, ...], list[Row]] = {}
    for r in rows:
        out.setdefault(tuple(str(r[k]) for k in keys), []).append(r)
    return out


def _pairs(rows: list[Row], a: str, b: str, noise: str) -> list[tuple[Row, Row]]:
    index = {
        (r["scene"], r["controller"], r["noise"], str(r["seed"])): r
        for r in rows
        if r.get("end_reason") != "error"
    }
    out = []
    for (scene, ctrl, nz, seed), r in sorted(index.items()):
        if ctrl == a and nz == noise and (scene, b, nz, seed) in index:
            out.append((r, index[(scene, b, nz, seed)]))
    return out


def paired(rows: list[Row], controllers: list[str], noises: list[str]) -> list[dict[str, Any]]:
    """Controllers compared on the same scenes, noise and seed (errors left out)."""
    out = []
    for noise in noises:
        for a, b in combinations(controllers, 2):
            pairs = _pairs(rows, a, b, noise)
            out.append(
                {
                    "noise": noise,
                    "a": a,
                    "b": b,
                    "pairs": len(pairs),
                    "success_mcnemar": mcnemar(
                        [_success(x) for x, _ in pairs], [_success(y) for _, y in pairs]
                    ),
                    "clearance_static_difference": paired_difference(
                        [number(x.get("min_clearance_static")) for x, _ in pairs],
                        [number(y.get("min_clearance_static")) for _, y in pairs],
                    ),
                    "clearance_dynamic_difference": paired_difference(
                        [number(x.get("min_clearance_dynamic")) for x, _ in pairs],
                        [number(y.get("min_clearance_dynamic")) for _, y in pairs],
                    ),
                }
            )
    return out


def _verdict(lo: float | None, hi: float | None, positive: bool = True) -> str:
    if lo is None or hi is None:
        return "no data"
    if (lo > 0) if positive else (hi < 0):
        return "holds"
    if (hi < 0) if positive else (lo > 0):
        return "does not hold (the opposite)"
    return "not shown (the 95 % interval includes no difference)"


def findings(rows: list[Row], noises: list[str]) -> list[dict[str, Any]]:
    """The paper's three findings, each with the numbers that decide it."""
    out: list[dict[str, Any]] = []
    for noise in noises:
        # the gap family is the paper's setting (the robot passes between a
        # likely-static and a likely-dynamic object); elsewhere the layout sets the
        # clearances, so the pooled figure says less
        for family in ("gap", "all"):
            scoped = rows if family == "all" else [r for r in rows if r["family"] == family]
            if family != "all" and not scoped:
                continue
            oa = [
                r
                for r in scoped
                if r["controller"] == "object-aware"
                and r["noise"] == noise
                and r.get("end_reason") != "error"
            ]
            both = [
                (number(r.get("min_clearance_dynamic")), number(r.get("min_clearance_static")))
                for r in oa
            ]
            diff = paired_difference([d for d, _ in both], [s for _, s in both])
            vs_naive = next((p for p in paired(scoped, ["object-aware", "naive"], [noise])), None)
            nd = vs_naive["clearance_dynamic_difference"] if vs_naive else bootstrap_mean([])
            v1, v2 = _verdict(diff["lo"], diff["hi"]), _verdict(nd["lo"], nd["hi"])
            out.append(
                {
                    "finding": "object-aware keeps more room from likely-dynamic than from "
                    "likely-static objects, and more than naive",
                    "noise": noise,
                    "family": family,
                    "dynamic_minus_static": diff,
                    "object_aware_minus_naive_dynamic": nd,
                    "verdict": v1 if v1 == v2 else f"{v1} (dynamic vs static); {v2} (vs naive)",
                }
            )
    for noise in noises:
        push = [
            r
            for r in rows
            if r["family"] == "push"
            and r["noise"] == noise
            and r["controller"] == "object-aware"
            and r.get("end_reason") != "error"
        ]
        col = wilson(sum(1 for r in push if int(number(r.get("collisions")) or 0) > 0), len(push))
        verdict = (
            "no data"
            if not push
            else ("holds" if col["k"] == 0 else f"does not hold ({col['k']} of {col['n']} collide)")
        )
        out.append(
            {
                "finding": "scene changes are survived without collision "
                "(object-aware, push family)",
                "noise": noise,
                "collision": col,
                "verdict": verdict,
            }
        )
    if "nominal" in noises and "high" in noises:
        classic = {
            nz: [
                r
                for r in rows
                if r["controller"] == "classic"
                and r["noise"] == nz
                and r.get("end_reason") != "error"
            ]
            for nz in ("nominal", "high")
        }
        rate = {
            nz: wilson(sum(1 for r in rs if stuck_or_infeasible(r)), len(rs))
            for nz, rs in classic.items()
        }
        others = [
            r
            for r in rows
            if r["controller"] != "classic"
            and r["noise"] == "high"
            and r.get("end_reason") != "error"
        ]
        other_rate = wilson(sum(1 for r in others if stuck_or_infeasible(r)), len(others))
        hi, lo = rate["high"], rate["nominal"]
        if hi["n"] == 0 or lo["n"] == 0:
            verdict = "no data"
        elif hi["lo"] is not None and lo["hi"] is not None and hi["lo"] > lo["hi"]:
            verdict = "holds"
        elif (hi["rate"] or 0) > (lo["rate"] or 0):
            verdict = "not shown (more often under noise, but the intervals overlap)"
        else:
            verdict = "does not hold"
        out.append(
            {
                "finding": "classic MPC gets stuck or infeasible more often under noise",
                "classic_nominal": lo,
                "classic_high": hi,
                "others_high": other_rate,
                "verdict": verdict,
            }
        )
    return out


def summarise(
    rows: list[Row],
    controllers: list[str],
    noises: list[str],
    families: list[str],
    wall_time: float,
    workers: int,
) -> dict[str, Any]:
    """The evaluation's summary: statistics per controller, noise and family, and overall."""
    groups = []
    for (ctrl, noise, family), rs in sorted(_by(rows, "controller", "noise", "family").items()):
        groups.append({"controller": ctrl, "noise": noise, "family": family, **group_stats(rs)})
    for (ctrl, noise), rs in sorted(_by(rows, "controller", "noise").items()):
        groups.append({"controller": ctrl, "noise": noise, "family": "all", **group_stats(rs)})
    walls = [w for r in rows if (w := number(r.get("wall_time"))) is not None]
    runs = [w for r in rows if (w := number(r.get("run_wall_time"))) is not None]
    over = [w for r in rows if (w := number(r.get("overhead"))) is not None]
    ratio = [
        o / w
        for r in rows
        if (o := number(r.get("overhead"))) is not None
        and (w := number(r.get("run_wall_time"))) is not None
        and w > 0
    ]
    return {
        "episodes": len(rows),
        "controllers": controllers,
        "noise": noises,
        "families": families,
        "groups": groups,
        "paired": paired(rows, controllers, noises),
        "findings": findings(rows, noises),
        "throughput": {
            "workers": workers,
            "wall_time": wall_time,
            "episodes_per_hour": 3600.0 * len(walls) / wall_time if wall_time > 0 else None,
            "episode_wall_time_median": median(walls) if walls else None,
            "run_wall_time_median": median(runs) if runs else None,
            "overhead_median": median(over) if over else None,
            "overhead_over_run_median": median(ratio) if ratio else None,
        },
    }
