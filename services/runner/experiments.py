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
import tomllib
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from services.runner.analysis import consistency_track, max_abs_lateral, region_reach
from services.runner.config import RunSettings
from services.runner.figures import GridSnapshot
from services.runner.record import RunRecord
from services.runner.stack import toml_value
from services.simulator.scenario import scenario_path

GAMMAS = (0.03, 0.1, 0.3, 1.0)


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


def experiment_1(run: RunFn, out: Path, base: RunSettings) -> list[str]:
    dyn = relabelled("corridor", "drawer", "drawer_wheeled", out / "scenarios")
    md = ["## 1. Consistency and CBF regions (`corridor`)", ""]
    rows: dict[str, list[Any]] = {}
    for label, scen in (("likely-static drawer", "corridor"), ("likely-dynamic drawer", str(dyn))):
        o = run(f"e1_{'static' if scen == 'corridor' else 'dynamic'}",
                base.model_copy(update={"scenario": scen}))
        reach = [r for g in o.grids if (r := region_reach(o.record, g, "drawer")) is not None]
        rows[label] = reach
        md.append(f"**{label}** (`{o.settings.out.name}/`): ![regions]({o.settings.out.name}/"
                  "regions.png)")
        md.append("")
        md.append("| t [s] | E[v] | unsafe reach [m] | cautious reach [m] |")
        md.append("|---|---|---|---|")
        picks = reach if len(reach) <= 6 else reach[:: max(1, len(reach) // 6)]
        md += [f"| {r.t:.1f} | {_fmt(r.consistency)} | {r.unsafe:.2f} | {r.cautious:.2f} |"
               for r in picks]
        md.append("")
    st, dy = rows["likely-static drawer"], rows["likely-dynamic drawer"]
    if st and dy:
        md.append(f"Static drawer: unsafe reach {st[0].unsafe:.2f} m at E[v] "
                  f"{_fmt(st[0].consistency)} -> {st[-1].unsafe:.2f} m at E[v] "
                  f"{_fmt(st[-1].consistency)}; cautious {st[0].cautious:.2f} -> "
                  f"{st[-1].cautious:.2f} m. Dynamic label at the end: unsafe "
                  f"{dy[-1].unsafe:.2f} m, cautious {dy[-1].cautious:.2f} m (E[v] "
                  f"{_fmt(dy[-1].consistency)}).")
        md.append("")
    return md


def experiment_2(run: RunFn, out: Path, base: RunSettings) -> list[str]:
    md = ["## 2. `gamma_bar` sweep (`corridor`)", "",
          "| gamma_bar | reached | time to goal [s] | min clearance to drawer [m] | "
          "min clearance to walls [m] | QP statuses |", "|---|---|---|---|---|---|"]
    for g in GAMMAS:
        o = run(f"e2_gamma_{g}", base.model_copy(update={"scenario": "corridor", "gamma": g}))
        s = o.summary
        mc = s["min_clearance"]
        walls = min((v for k, v in mc.items() if k.startswith("wall")), default=None)
        md.append(f"| {g} | {s['reached_goal']} | {_fmt(s['time_to_goal'], 1)} | "
                  f"{_fmt(mc.get('drawer'))} | {_fmt(walls)} | {s['qp_status']} |")
    md += ["", "Paths: " + ", ".join(f"[gamma {g}](e2_gamma_{g}/top_down.png)" for g in GAMMAS),
           ""]
    return md


def experiment_3(run: RunFn, out: Path, base: RunSettings) -> list[str]:
    md = ["## 3. Three controllers through `narrow_gap` (gamma_bar = 0.03)", "",
          "| controller | reached | time to goal [s] | clearance to likely-dynamic (left) [m] "
          "| clearance to likely-static (right) [m] | QP statuses |",
          "|---|---|---|---|---|---|"]
    cases = (("object-aware MPC-CBF", "semantic", "cbf"), ("naive MPC-CBF", "geometric", "cbf"),
             ("classic MPC", "geometric", "state"))
    for label, mode, ctl in cases:
        o = run(f"e3_{mode}_{ctl}", base.model_copy(update={
            "scenario": "narrow_gap", "map": mode, "controller": ctl, "gamma": 0.03}))
        s = o.summary
        mc = s["min_clearance"]
        md.append(f"| {label} | {s['reached_goal']} | {_fmt(s['time_to_goal'], 1)} | "
                  f"{_fmt(mc.get('drawer_left'))} | {_fmt(mc.get('drawer_right'))} | "
                  f"{s['qp_status']} |")
    md += ["", " ".join(f"![{m}-{c}](e3_{m}_{c}/top_down.png)" for _, m, c in cases), ""]
    return md


def experiment_4(run: RunFn, out: Path, base: RunSettings) -> list[str]:
    o = run("e4_scene_change", base.model_copy(update={"scenario": "scene_change"}))
    s = o.summary
    track = consistency_track(o.record, "drawer")
    ids = list(dict.fromkeys(oid for _, oid, _ in track))
    low = [t for t, _, ev in track if ev < 0.4]
    md = ["## 4. Scene change (`scene_change`)", "",
          "![regions](e4_scene_change/regions.png) "
          "![consistency](e4_scene_change/consistency.png)", "",
          f"- reached the goal: {s['reached_goal']} (time {_fmt(s['time_to_goal'], 1)} s), "
          f"collisions {s['collisions']}",
          f"- mapped ids of the drawer over the run: {ids} "
          f"({'re-created after the push' if len(ids) > 1 else 'never re-created'})",
          f"- first E[v] < 0.4 at t = {_fmt(low[0] if low else None, 1)} s",
          f"- largest |y| of the path while passing the drawer: "
          f"{max_abs_lateral(o.record, 3.0, 6.0):.2f} m",
          f"- min clearance to the drawer: {_fmt(s['min_clearance'].get('drawer'))} m", ""]
    reach = [r for g in o.grids if (r := region_reach(o.record, g, "drawer")) is not None]
    if reach:
        md += ["| t [s] | E[v] | unsafe reach [m] |", "|---|---|---|"]
        md += [f"| {r.t:.1f} | {_fmt(r.consistency)} | {r.unsafe:.2f} |" for r in reach]
        md.append("")
    return md


EXPERIMENTS = (experiment_1, experiment_2, experiment_3, experiment_4)


def run_all(run: RunFn, out: Path, base: RunSettings, only: set[int] | None = None) -> Path:
    """Run the experiment set and write ``out/report.md``; returns its path."""
    out.mkdir(parents=True, exist_ok=True)
    md = ["# semnav experiments", "",
          "Every run is the whole stack of separate processes over Zenoh, in lockstep, "
          f"seed {base.seed}. Each run's directory holds run.json, trajectory.csv, "
          "objects.csv and its figures.", ""]
    for i, exp in enumerate(EXPERIMENTS, start=1):
        if only is None or i in only:
            md += exp(run, out, base)
    path = out / "report.md"
    path.write_text("\n".join(md) + "\n")
    (out / "experiments.json").write_text(json.dumps({"experiments": sorted(only or {1, 2, 3, 4}),
                                                      "seed": base.seed}, indent=2))
    return path
