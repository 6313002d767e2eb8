"""Issue 14's must: a U of shelving opening toward the robot with the goal straight behind
it is solved with the global planner (goal reached, no collision) and not without it (the
local MPC-CBF drives into the U and stays there: the controller says ``stuck`` and the run
ends ``stuck``).

The scenes are generated (``tests.planner.dead_end``); ``make test`` runs the default U
both ways, the slow marker every variant.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from services.runner.config import PlannerMode, RunSettings
from services.runner.run import Run
from tests.planner.dead_end import VARIANTS, DeadEnd


def run(scene: DeadEnd, planner: PlannerMode, tmp: Path, max_time: float) -> dict[str, object]:
    scenario = scene.write(tmp)
    out = tmp / f"{scene.name}_{planner}"
    summary = Run(
        RunSettings(
            scenario=str(scenario),
            planner=planner,
            max_time=max_time,
            out=out,
        ),
        progress=False,
    ).execute()
    return summary


def check_solved(s: dict[str, object]) -> None:
    assert s["reached_goal"], (s["end_reason"], s["final_distance_to_goal"])
    assert s["collisions"] == 0
    planner = s["planner"]
    assert isinstance(planner, dict) and planner["paths"].get("ok", 0) > 0


def check_fails(s: dict[str, object], scene: DeadEnd) -> None:
    # it fails: the run's progress rule ends it stuck, or it stands in the U until the time
    # limit (a recovery step out of a grown region restarts the progress window)
    assert not s["reached_goal"] and s["end_reason"] in ("stuck", "timeout")
    assert s["collisions"] == 0
    assert s["planner"] is None  # no planner in the stack
    statuses = s["qp_status"]
    assert isinstance(statuses, dict) and statuses.get("stuck", 0) > 0
    # it stands in the U: still farther from the goal than the back shelf's far side
    dist = s["final_distance_to_goal"]
    assert isinstance(dist, float) and dist > scene.behind + scene.thickness


def test_dead_end_is_solved_with_the_planner_and_not_without(tmp_path: Path) -> None:
    scene = VARIANTS[0]
    check_solved(run(scene, "on", tmp_path, 60.0))
    check_fails(run(scene, "off", tmp_path, 25.0), scene)


@pytest.mark.slow
@pytest.mark.parametrize("scene", VARIANTS[1:], ids=lambda v: v.name)
def test_dead_end_variants(scene: DeadEnd, tmp_path: Path) -> None:
    check_solved(run(scene, "on", tmp_path, 60.0))
    check_fails(run(scene, "off", tmp_path, 30.0), scene)
