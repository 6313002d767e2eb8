"""report.md and its figures, from the rows and the summary (pure but for the files)."""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
from matplotlib.axes import Axes
from matplotlib.figure import Figure

from services.runner.evaluation.summary import number

Row = dict[str, Any]


def _finish(fig: Figure, axes: Iterable[Axes], path: Path) -> None:
    """Legends on the axes that have labelled artists, then ``fig`` saved to ``path``."""
    for ax in axes:
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _pct(rate: dict[str, Any]) -> str:
    if rate["rate"] is None:
        return "-"
    return f"{100 * rate['rate']:.0f} % [{100 * rate['lo']:.0f}, {100 * rate['hi']:.0f}]"


def _mean(m: dict[str, Any], unit: str = "") -> str:
    if m["mean"] is None:
        return "-"
    return f"{m['mean']:.2f}{unit} [{m['lo']:.2f}, {m['hi']:.2f}]"


def _group(summary: dict[str, Any], ctrl: str, noise: str, family: str) -> dict[str, Any] | None:
    return next(
        (
            g
            for g in summary["groups"]
            if g["controller"] == ctrl and g["noise"] == noise and g["family"] == family
        ),
        None,
    )


def success_plot(summary: dict[str, Any], path: Path) -> None:
    """Success rates with their Wilson intervals, per family and controller."""
    fams = [*summary["families"], "all"]
    ctrls, noises = summary["controllers"], summary["noise"]
    fig, axes = plt.subplots(1, len(noises), figsize=(5 * len(noises), 3.6), squeeze=False)
    width = 0.8 / max(1, len(ctrls))
    for ax, noise in zip(axes[0], noises, strict=True):
        for i, ctrl in enumerate(ctrls):
            xs, ys, lo, hi = [], [], [], []
            for j, fam in enumerate(fams):
                g = _group(summary, ctrl, noise, fam)
                if g is None or g["rates"]["success"]["rate"] is None:
                    continue
                s = g["rates"]["success"]
                xs.append(j + (i - (len(ctrls) - 1) / 2) * width)
                ys.append(s["rate"])
                lo.append(s["rate"] - s["lo"])
                hi.append(s["hi"] - s["rate"])
            ax.bar(xs, ys, width, yerr=[lo, hi], capsize=2, label=ctrl)
        ax.set_xticks(range(len(fams)), fams, rotation=20)
        ax.set_ylim(0, 1.05)
        ax.set_ylabel("success rate (95 % Wilson)")
        ax.set_title(f"noise: {noise}")
    _finish(fig, axes[0], path)


def clearance_plot(rows: list[Row], summary: dict[str, Any], path: Path) -> None:
    """The minimum clearance (m) per controller and noise preset."""
    ctrls, noises = summary["controllers"], summary["noise"]
    fig, axes = plt.subplots(1, len(noises), figsize=(5 * len(noises), 4), squeeze=False)
    for ax, noise in zip(axes[0], noises, strict=True):
        for ctrl in ctrls:
            pts = [
                (s, d)
                for r in rows
                if r["controller"] == ctrl
                and r["noise"] == noise
                and (s := number(r.get("min_clearance_static"))) is not None
                and (d := number(r.get("min_clearance_dynamic"))) is not None
            ]
            if pts:
                ax.scatter([p[0] for p in pts], [p[1] for p in pts], s=14, label=ctrl, alpha=0.7)
        lim = max(
            [1.0]
            + [
                v
                for r in rows
                for k in ("min_clearance_static", "min_clearance_dynamic")
                if (v := number(r.get(k))) is not None
            ]
        )
        ax.plot([0, lim], [0, lim], "k:", lw=0.8)
        ax.set_xlabel("min clearance to likely-static objects, m")
        ax.set_ylabel("min clearance to likely-dynamic objects, m")
        ax.set_title(f"noise: {noise}; above the line: more room from dynamic", fontsize=9)
    _finish(fig, axes[0], path)


def ttg_cdf_plot(rows: list[Row], summary: dict[str, Any], path: Path) -> None:
    """Cumulative distribution of the time to goal (s) per controller and noise preset."""
    fig, ax = plt.subplots(figsize=(6, 4))
    for ctrl in summary["controllers"]:
        for noise in summary["noise"]:
            rs = [r for r in rows if r["controller"] == ctrl and r["noise"] == noise]
            if not rs:
                continue
            ratio = sorted(
                t / o
                for r in rs
                if r.get("end_reason") == "goal_reached"
                and (t := number(r.get("time_to_goal"))) is not None
                and (o := number(r.get("optimal_time")))
            )
            ys = [(i + 1) / len(rs) for i in range(len(ratio))]  # failures never arrive
            ax.step(
                ratio,
                ys,
                where="post",
                label=f"{ctrl}, {noise}",
                ls="-" if noise == summary["noise"][0] else "--",
            )
    ax.set_xlabel("time to goal / optimal time")
    ax.set_ylabel("fraction of episodes at the goal")
    ax.set_ylim(0, 1.02)
    _finish(fig, [ax], path)


def _sets_clause(sets: dict[str, dict[str, Any]]) -> str:
    """``; settings a.b = v, ...`` of an evaluation's ``set``, or nothing."""
    items = [f"`{svc}.{k} = {v!r}`" for svc, values in sets.items() for k, v in values.items()]
    return f"; settings {', '.join(items)}" if items else ""


def write_report(
    out: Path, rows: list[Row], summary: dict[str, Any], settings: dict[str, Any]
) -> Path:
    """report.md in ``out`` with its figures (figures/*.png)."""
    figs = out / "figures"
    figs.mkdir(parents=True, exist_ok=True)
    success_plot(summary, figs / "success.png")
    clearance_plot(rows, summary, figs / "clearance.png")
    ttg_cdf_plot(rows, summary, figs / "time_to_goal_cdf.png")
    tp = summary["throughput"]
    lines = [
        "# Evaluation",
        "",
        f"{summary['episodes']} episodes: families {', '.join(summary['families'])}; "
        f"{settings['scenes_per_family']} scenes per family, seed {settings['seed']}; "
        f"controllers {', '.join(summary['controllers'])}; noise "
        f"{', '.join(summary['noise'])}; gamma_bar {settings['gamma']}; time limit "
        f"{settings['time_limit_factor']} x the shortest path's time at "
        f"{settings['nominal_speed']} m/s (at least {settings['time_limit_min']} s)"
        + _sets_clause(settings.get("set") or {})
        + ".",
        "",
        "Rates with 95 % Wilson intervals, means with 95 % bootstrap intervals. "
        "`stuck`: the robot moved less than 0.25 m in 10 s of simulated time. "
        "Noise presets: `compose/noise.toml` (`high` = the paper's real-robot "
        "conditions, see that file).",
        "",
        "## Findings",
        "",
    ]
    for f in summary["findings"]:
        scope = {"gap": ", gap family: the paper's setting", "all": ", all families"}
        where = f" ({f['noise']} noise{scope.get(f.get('family', ''), '')})" if "noise" in f else ""
        lines.append(f"- **{f['finding']}**{where}: {f['verdict']}.")
        if "dynamic_minus_static" in f:
            lines.append(
                f"  Object-aware, min clearance to dynamic minus to static (paired "
                f"per episode): {_mean(f['dynamic_minus_static'], ' m')}; "
                f"object-aware minus naive, to dynamic (paired per scene): "
                f"{_mean(f['object_aware_minus_naive_dynamic'], ' m')}."
            )
        if "collision" in f:
            lines.append(f"  Collision rate: {_pct(f['collision'])} of {f['collision']['n']}.")
        if "classic_high" in f:
            lines.append(
                f"  Stuck, timed out or infeasible: classic {_pct(f['classic_nominal'])}"
                f" nominal, {_pct(f['classic_high'])} high; the other controllers "
                f"under high noise {_pct(f['others_high'])}."
            )
    lines += ["", "## Success by family and controller", ""]
    head = "| controller | noise | " + " | ".join([*summary["families"], "all"]) + " |"
    lines += [head, "|" + "---|" * (2 + len(summary["families"]) + 1)]
    for ctrl in summary["controllers"]:
        for noise in summary["noise"]:
            cells = []
            for fam in [*summary["families"], "all"]:
                g = _group(summary, ctrl, noise, fam)
                cells.append("-" if g is None else _pct(g["rates"]["success"]))
            lines.append(f"| {ctrl} | {noise} | " + " | ".join(cells) + " |")
    lines += [
        "",
        "![success](figures/success.png)",
        "",
        "## All families: outcomes and means",
        "",
        "| controller | noise | n | success | collision | timeout | stuck | error | "
        "time to goal | path efficiency | clearance static | clearance dynamic | score |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for ctrl in summary["controllers"]:
        for noise in summary["noise"]:
            g = _group(summary, ctrl, noise, "all")
            if g is None:
                continue
            r, m = g["rates"], g["means"]
            lines.append(
                f"| {ctrl} | {noise} | {g['episodes']} | {_pct(r['success'])} | "
                f"{_pct(r['collision'])} | {_pct(r['timeout'])} | {_pct(r['stuck'])} | "
                f"{_pct(r['error'])} | {_mean(m['time_to_goal'], ' s')} | "
                f"{_mean(m['path_efficiency'])} | {_mean(m['min_clearance_static'], ' m')} | "
                f"{_mean(m['min_clearance_dynamic'], ' m')} | {_mean(m['score'])} |"
            )
    lines += [
        "",
        "## Paired comparisons (same scene, noise and seed)",
        "",
        "| noise | a | b | pairs | only a succeeds | only b succeeds | McNemar p | "
        "clearance static a - b | clearance dynamic a - b |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for p in summary["paired"]:
        mc = p["success_mcnemar"]
        lines.append(
            f"| {p['noise']} | {p['a']} | {p['b']} | {p['pairs']} | {mc['a_only']} | "
            f"{mc['b_only']} | {mc['p_value']:.3g} | "
            f"{_mean(p['clearance_static_difference'], ' m')} | "
            f"{_mean(p['clearance_dynamic_difference'], ' m')} |"
        )
    lines += [
        "",
        "![clearance](figures/clearance.png)",
        "",
        "![time to goal](figures/time_to_goal_cdf.png)",
        "",
        "## Failures",
        "",
    ]
    failures = [r for r in rows if r.get("end_reason") != "goal_reached"]
    if not failures:
        lines.append("None.")
    for r in failures:
        rel = f"episodes/{r['episode']}"
        extra = f" at t = {r['stuck_time']} s" if r.get("stuck_time") not in (None, "") else ""
        err = f": {r['error']}" if r.get("error") else ""
        lines.append(
            f"- `{r['episode']}`: **{r['end_reason']}**{extra}{err} "
            f"([folder]({rel}/), [top_down.png]({rel}/top_down.png))"
        )
    lines += [
        "",
        "## Throughput",
        "",
        f"{tp['workers']} workers, wall time {tp['wall_time']:.0f} s, "
        f"{(tp['episodes_per_hour'] or 0):.0f} episodes per hour; per episode (median) "
        f"{(tp['episode_wall_time_median'] or 0):.1f} s of wall time, of which the run "
        f"itself {(tp['run_wall_time_median'] or 0):.1f} s and the overhead (stack "
        f"start and stop, figures, bookkeeping) {(tp['overhead_median'] or 0):.1f} s "
        f"({100 * (tp['overhead_over_run_median'] or 0):.0f} % of the run).",
        "",
    ]
    path = out / "report.md"
    path.write_text("\n".join(lines))
    return path
