"""The paper's experiment set, run through the real stack, with a markdown report.

1. ``corridor``: the drawer's unsafe and cautious regions shrink as its consistency
   rises; labelled likely-dynamic, the unsafe region grows while the cautious band keeps
   its width.
2. ``gamma_bar`` sweep on ``corridor``: smaller values are more conservative.
3. ``narrow_gap`` with the three controllers at gamma_bar = 0.03: the object-aware
   MPC-CBF passes closer to the likely-static drawer; the naive one takes the middle.
4. ``scene_change``: after the push the drawer's consistency drops and its unsafe region
   grows; once E[v] < 0.4 it is re-created at its new pose and the robot goes on.
"""

from __future__ import annotations

import json
import math
import tomllib
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from services.foundation.scenario import scenario_path
from services.runner.analysis import consistency_track, max_abs_lateral, region_reach
from services.runner.config import RunSettings
from services.runner.figures import GridSnapshot, regions_over_time
from services.runner.findings import FINDINGS, GAMMAS, Finding
from services.runner.record import RunRecord
from services.runtime import toml_value


@dataclass
class RunOutcome:
    """What an experiment needs from one finished run."""

    label: str
    settings: RunSettings
    summary: dict[str, Any]
    record: RunRecord
    grids: list[GridSnapshot] = field(default_factory=list)


RunFn = Callable[[str, RunSettings], RunOutcome]


def scenario_toml(data: dict[str, Any]) -> str:
    """Write a parsed scenario back as TOML (the scenario format's tables only)."""
    lines = [f"{k} = {toml_value(v)}" for k, v in data.items() if not isinstance(v, dict | list)]
    for table in ("robot", "goal"):
        if table in data:
            lines.append(f"[{table}]")
            lines += [f"{k} = {toml_value(v)}" for k, v in data[table].items()]
    for array in ("objects", "events"):
        for item in data.get(array, []):
            lines.append(f"[[{array}]]")
            lines += [f"{k} = {toml_value(v)}" for k, v in item.items()]
    return "\n".join(lines) + "\n"


def relabelled(scenario: str, obj: str, new_class: str, out_dir: Path) -> Path:
    """A copy of ``scenario`` with object ``obj`` given class ``new_class``."""
    data = tomllib.loads(scenario_path(scenario).read_text())
    for o in data["objects"]:
        if o["name"] == obj:
            o["class"] = new_class
    data["name"] = f"{data['name']}_{obj}_{new_class}"
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / f"{data['name']}.toml"
    path.write_text(scenario_toml(data))
    return path


def _fmt(v: float | None, nd: int = 2) -> str:
    return "-" if v is None else f"{v:.{nd}f}"


Section = tuple[list[str], dict[str, Any]]
"""Markdown lines of a report section, and its numbers (for experiments.json and tests)."""


def _outcome_table(heading: str, names: tuple[str, str, str], rows: list[str]) -> list[str]:
    """A section's heading and its table of runs, one run a row (:func:`_outcome_row`).

    The columns: the run's case, whether and when it reached the goal, two clearances
    and its QP statuses; ``names`` names the case's column and the two clearances'.
    """
    case, first, second = names
    return [
        heading,
        "",
        f"| {case} | reached | time to goal [s] | {first} | {second} | QP statuses |",
        "|---|---|---|---|---|---|",
        *rows,
    ]


def _outcome_row(
    case: str, summary: dict[str, Any], clearances: tuple[float | None, float | None]
) -> str:
    """One run's row of an :func:`_outcome_table` (its run.json ``summary``; clearances m)."""
    first, second = clearances
    return (
        f"| {case} | {summary['reached_goal']} | {_fmt(summary['time_to_goal'], 1)} | "
        f"{_fmt(first)} | {_fmt(second)} | {summary['qp_status']} |"
    )


def experiment_1(run: RunFn, out: Path, base: RunSettings) -> Section:
    """Experiment 1: the drawer's regions against its consistency (static, then dynamic)."""
    dyn = relabelled("corridor", "drawer", "drawer_wheeled", out / "scenarios")
    md = [
        "## 1. Consistency and CBF regions (`corridor`)",
        "",
        "Reach of the drawer's regions from its surface toward the robot's path, on the "
        "CBF the controller used, as the drawer's consistency E[v] evolves. In the first "
        "frames the face toward the path is seen from afar and only partly mapped, so the "
        "unsafe reach starts short and grows as that face fills in.",
        "",
    ]
    facts: dict[str, Any] = {}
    for key, label, scen in (
        ("static", "likely-static drawer", "corridor"),
        ("dynamic", "likely-dynamic drawer", str(dyn)),
    ):
        o = run(f"e1_{key}", base.model_copy(update={"scenario": scen}))
        reach = [r for g in o.grids if (r := region_reach(o.record, g, "drawer")) is not None]
        facts[key] = [
            {"t": r.t, "consistency": r.consistency, "unsafe": r.unsafe, "cautious": r.cautious}
            for r in reach
        ]
        md += [
            f"**{label}** (`e1_{key}/`): ![regions](e1_{key}/regions.png)",
            "",
            "| t [s] | E[v] | unsafe reach [m] | cautious reach [m] | band [m] |",
            "|---|---|---|---|---|",
        ]
        picks = reach if len(reach) <= 8 else reach[:: max(1, len(reach) // 8)]
        md += [
            f"| {r.t:.1f} | {_fmt(r.consistency)} | {r.unsafe:.2f} | {r.cautious:.2f} | "
            f"{r.cautious - r.unsafe:.2f} |"
            for r in picks
        ]
        md.append("")
    st, dy = facts["static"], facts["dynamic"]

    def band(r: dict[str, Any]) -> float:
        return float(r["cautious"] - r["unsafe"])

    if st and dy:
        md.append(
            f"Static: unsafe reach {st[0]['unsafe']:.2f} -> {st[-1]['unsafe']:.2f} m and "
            f"cautious {st[0]['cautious']:.2f} -> {st[-1]['cautious']:.2f} m as E[v] rises "
            f"{_fmt(st[0]['consistency'])} -> {_fmt(st[-1]['consistency'])}. Labelled "
            f"likely-dynamic, the unsafe reach ends at {dy[-1]['unsafe']:.2f} m while the "
            f"cautious band (cautious - unsafe) is {band(dy[-1]):.2f} m against "
            f"{band(st[-1]):.2f} m."
        )
        md.append("")
    return md, facts


def experiment_2(run: RunFn, out: Path, base: RunSettings) -> Section:
    """Experiment 2: the ``gamma_bar`` sweep on ``corridor``."""
    facts: dict[str, Any] = {}
    rows: list[str] = []
    for g in GAMMAS:
        o = run(f"e2_gamma_{g}", base.model_copy(update={"scenario": "corridor", "gamma": g}))
        s = o.summary
        mc = s["min_clearance"]
        walls = min((v for k, v in mc.items() if k.startswith("wall")), default=None)
        facts[str(g)] = {
            "reached": s["reached_goal"],
            "drawer": mc.get("drawer"),
            "walls": walls,
            "collisions": s["collisions"],
        }
        rows.append(_outcome_row(str(g), s, (mc.get("drawer"), walls)))
    md = _outcome_table(
        "## 2. `gamma_bar` sweep (`corridor`)",
        ("gamma_bar", "min clearance to drawer [m]", "min clearance to walls [m]"),
        rows,
    )
    md += ["", "Paths: " + ", ".join(f"[gamma {g}](e2_gamma_{g}/top_down.png)" for g in GAMMAS), ""]
    return md, facts


def experiment_3(run: RunFn, out: Path, base: RunSettings) -> Section:
    """Experiment 3: ``narrow_gap`` with the three controllers at gamma_bar = 0.03."""
    cases = (
        ("object-aware MPC-CBF", "semantic", "cbf"),
        ("naive MPC-CBF", "geometric", "cbf"),
        ("classic MPC", "geometric", "state"),
    )
    facts: dict[str, Any] = {}
    rows: list[str] = []
    for label, mode, ctl in cases:
        o = run(
            f"e3_{mode}_{ctl}",
            base.model_copy(
                update={"scenario": "narrow_gap", "map": mode, "controller": ctl, "gamma": 0.03}
            ),
        )
        s = o.summary
        mc = s["min_clearance"]
        facts[f"{mode}_{ctl}"] = {
            "reached": s["reached_goal"],
            "time": s["time_to_goal"],
            "dynamic": mc.get("drawer_left"),
            "static": mc.get("drawer_right"),
            "collisions": s["collisions"],
        }
        rows.append(_outcome_row(label, s, (mc.get("drawer_left"), mc.get("drawer_right"))))
    md = _outcome_table(
        "## 3. Three controllers through `narrow_gap` (gamma_bar = 0.03)",
        (
            "controller",
            "clearance to likely-dynamic (left) [m]",
            "clearance to likely-static (right) [m]",
        ),
        rows,
    )
    md += ["", " ".join(f"![{m}-{c}](e3_{m}_{c}/top_down.png)" for _, m, c in cases), ""]
    return md, facts


def experiment_4(run: RunFn, out: Path, base: RunSettings) -> Section:
    """Experiment 4: the shoved drawer of ``scene_change``.

    The shove, with the base's planner setting; with the planner on, also the paper's
    local-only controller (``e4_scene_change_local``): the global path turns the robot,
    and so its camera, away from the inconsistent drawer, which can then leave the view
    before the outlier that would remove it, so the removal and re-creation of the map
    is checked on the local run, where the drawer stays in view as in the paper.
    """
    md, facts = _scene_change(
        run("e4_scene_change", base.model_copy(update={"scenario": "scene_change"})),
        "e4_scene_change",
        base.gamma,
        "",
    )
    if base.planner == "on":
        local = run(
            "e4_scene_change_local",
            base.model_copy(update={"scenario": "scene_change", "planner": "off"}),
        )
        more, facts["local"] = _scene_change(
            local, "e4_scene_change_local", base.gamma, " without the planner (`--planner off`)"
        )
        md += more
    return md, facts


def _scene_change(o: RunOutcome, label: str, gamma: float, how: str) -> Section:
    s = o.summary
    track = consistency_track(o.record, "drawer")
    ids = list(dict.fromkeys(oid for _, oid, _ in track))
    push = next((e["t"] for e in o.record.events if e["kind"] == "object_move_started"), None)
    facts: dict[str, Any] = {
        "reached": s["reached_goal"],
        "collisions": s["collisions"],
        "ids": ids,
        "push": push,
        "deviation": max_abs_lateral(o.record, 3.0, 6.0),
    }
    lines = [f"- the drawer is shoved toward the path at t = {_fmt(push, 1)} s"]
    if len(ids) > 1:
        old = [(t, ev) for t, oid, ev in track if oid == ids[0]]
        new = [(t, ev) for t, oid, ev in track if oid == ids[1]]
        err = _recreated_error(o.record, ids[1])
        facts.update(
            {
                "old_last_consistency": old[-1][1],
                "removed_after": old[-1][0],
                "recreated_at": new[0][0],
                "recreated_error": err,
                "new_final_consistency": new[-1][1],
            }
        )
        lines.append(
            f"- its E[v] falls to {old[-1][1]:.2f} at t = {old[-1][0]:.1f} s; the next outlier "
            f"takes it below 0.4 and it is removed; it is re-created as object {ids[1]} at "
            f"t = {new[0][0]:.1f} s with E[v] {new[0][1]:.2f}, {err:.3f} m from its new pose, "
            f"and rises to {new[-1][1]:.2f}"
        )
    else:
        lines.append(f"- never re-created (mapped ids {ids})")
    md = [
        f"## 4. Scene change (`scene_change`){how}",
        "",
        f"![regions]({label}/regions.png) ![consistency]({label}/consistency.png)",
        "",
        f"- reached the goal: {s['reached_goal']} (time {_fmt(s['time_to_goal'], 1)} s), "
        f"collisions {s['collisions']}",
        *lines,
        f"- largest |y| of the path while passing the drawer: {facts['deviation']:.2f} m",
        f"- min clearance to the drawer: {_fmt(s['min_clearance'].get('drawer'))} m",
        "",
    ]
    pairs = [(g, r) for g in o.grids if (r := region_reach(o.record, g, "drawer")) is not None]
    reach = [r for _, r in pairs]
    facts["reach"] = [{"t": r.t, "consistency": r.consistency, "unsafe": r.unsafe} for r in reach]
    if push is not None and pairs:
        before = [p for p in pairs if p[1].t < push]
        after = [p for p in pairs if push <= p[1].t <= push + 1.0]
        story = [(before[-1] if before else pairs[0], "before the push")]
        if after:
            story.append((max(after, key=lambda p: p[1].unsafe), "inconsistent"))
        later = [p for p in pairs if p[1].t >= push + 2.0]
        if later:
            story += [(later[0], "re-created"), (pairs[-1], "end")]
        regions_over_time(
            o.record,
            [g for (g, _), _ in story],
            o.settings.out / "regions.png",
            f"scene_change: the shoved drawer's regions (gamma {gamma})",
            [c for _, c in story],
        )
    if reach:
        md += ["| t [s] | E[v] | unsafe reach [m] |", "|---|---|---|"]
        md += [f"| {r.t:.1f} | {_fmt(r.consistency)} | {r.unsafe:.2f} |" for r in reach[:12]]
        md.append("")
    return md, facts


def _recreated_error(rec: RunRecord, oid: int) -> float:
    """Planar distance of a re-created object's first position from the true pose."""
    first = next(o for o in rec.objects if o.id == oid)
    row = min(rec.truth, key=lambda r: abs(r.t - first.t))
    cx, cy = row.boxes["drawer"][:2]
    return math.hypot(first.x - cx, first.y - cy)


EXPERIMENTS = (experiment_1, experiment_2, experiment_3, experiment_4)


def run_all(
    run: RunFn, out: Path, base: RunSettings, only: set[int] | None = None
) -> tuple[Path, list[Finding]]:
    """Run the experiment set, check the paper's findings and write the report.

    Run the experiment set, check the paper's findings on its numbers and write
    ``out/report.md`` and ``out/experiments.json`` (with ``findings``); returns the
    report's path and the findings.
    """
    out.mkdir(parents=True, exist_ok=True)
    md = [
        "# semnav experiments",
        "",
        "Every run is the whole stack of separate processes over Zenoh, in lockstep, "
        f"seed {base.seed}. Each run's directory holds run.json, trajectory.csv, "
        "objects.csv and its figures.",
        "",
    ]
    facts: dict[str, Any] = {"seed": base.seed}
    found: list[Finding] = []
    for i, (exp, check) in enumerate(zip(EXPERIMENTS, FINDINGS, strict=True), start=1):
        if only is None or i in only:
            lines, numbers = exp(run, out, base)
            md += lines
            facts[str(i)] = numbers
            found += check(numbers)
    md += ["## Findings", "", "| experiment | claim | holds | measured |", "|---|---|---|---|"]
    md += [
        f"| {x.experiment} | {x.claim} | {'yes' if x.passed else '**NO**'} | {x.detail} |"
        for x in found
    ]
    facts["findings"] = [
        {"experiment": x.experiment, "claim": x.claim, "passed": x.passed, "detail": x.detail}
        for x in found
    ]
    path = out / "report.md"
    path.write_text("\n".join(md) + "\n")
    (out / "experiments.json").write_text(json.dumps(facts, indent=2))
    return path, found
