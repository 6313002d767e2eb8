"""What a run leaves in its output directory: run.json, the CSVs, the grid and figures."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from services.runner.config import RunSettings
from services.runner.faults import FaultSchedule, fault_report, first_output_after, output_walls
from services.runner.figures import GridSnapshot, consistency_plot, regions_over_time, top_down
from services.runner.record import RunRecord, summary, write_csvs

SIMULATOR_RESTARTED = "simulator_restarted"
"""End reason of a run whose simulator restarted: the new one starts its scenario again
from t = 0 (robot at its start, objects at their scripted start) while perception's
localisation, the mapper's library and the controller's goal carry on from the old world,
so the rest of the record would not be one closed-loop run. Such a run is invalid
(run.json ``valid: false``) and ``semnav run`` exits with its invalid-run code."""
INVALID_END_REASONS = frozenset({SIMULATOR_RESTARTED})


def write_outputs(
    out: Path,
    scenario: str,
    settings: RunSettings,
    services: list[str],
    rec: RunRecord,
    faults: FaultSchedule,
    dropped: int,
    services_end: list[dict[str, Any]],
    grids: list[GridSnapshot],
    last_grid: GridSnapshot | None,
) -> dict[str, Any]:
    """Write a finished run's files into ``out`` and return its run.json summary.

    ``scenario`` is the scenario's name, ``services`` (run.json's ``settings.services``)
    the names of the services installed in this environment (``available_services``:
    what a stack could run, not the ones this run's stack ran, which ``services_end`` has),
    ``dropped`` what the run's capture lost (must be 0), ``services_end`` the supervisor's
    view of every service at the end (GET /services rows), ``grids`` the kept CBF grids
    and ``last_grid`` the newest one (saved as grid_final.npz).
    """
    s = settings
    given = {
        "scenario": scenario,
        "map": s.map,
        "controller": s.controller,
        "planner": s.planner,
        "gamma": s.gamma,
        "clock": s.clock,
        "seed": s.seed,
        "max_time": s.max_time,
        "services": services,
    }
    result = summary(rec, given)
    result["valid"] = rec.end_reason not in INVALID_END_REASONS
    result["invalid_reason"] = (
        None
        if result["valid"]
        else next((e["reason"] for e in reversed(rec.events) if e["kind"] == rec.end_reason), "")
    )
    if s.faults:
        given["faults"] = [f.model_dump() for f in s.faults]
        for ev in faults.events:  # the window ends at the first fresh output
            if ev.spec.action in ("kill", "freeze"):
                ev.fresh_wall = first_output_after(
                    output_walls(ev.spec.service, rec), ev.injected_wall
                )
        result["faults"] = [fault_report(ev, rec.truth, rec.libraries) for ev in faults.events]
    result["recorder_dropped"] = dropped
    result["services"] = {
        r["name"]: {
            "restarts": r["restarts"],
            "alive": r["alive"],
            "state": r["state"],
            "counters": (r.get("last_status") or {}).get("counters", {}),
        }
        for r in services_end
    }
    (out / "run.json").write_text(json.dumps(result, indent=2))
    if rec.paths:
        (out / "paths.json").write_text(json.dumps(rec.paths))
    write_csvs(rec, out)
    title = (
        f"{scenario}: {s.map} map, {s.controller} controller, gamma {s.gamma} ({rec.end_reason})"
    )
    if last_grid is not None:
        np.savez_compressed(
            out / "grid_final.npz",
            h=last_grid.h,
            object_id=np.asarray(last_grid.object_id),
            origin=np.array(last_grid.origin),
            resolution=last_grid.resolution,
            t=last_grid.t,
        )
    if s.figures != "failures" or rec.end_reason != "goal_reached":
        top_down(rec, last_grid, out / "top_down.png", title)
    if s.figures == "all" and grids:
        regions_over_time(rec, grids, out / "regions.png", title)
    if s.figures == "all" and rec.objects:
        consistency_plot(rec, out / "consistency.png", title)
    return result
