"""Issue 14's must: a U of shelving opening toward the robot with the goal straight behind
it is solved with the global planner (goal reached, no collision) and not without it (the
local MPC-CBF drives into the U and stays there: the controller says ``stuck`` and the run
ends ``stuck``).

The scenes are the files in ``tests/planner/scenes`` (each says its U's dimensions);
``make test`` runs the default U (``dead_end_a``) both ways, the slow marker every variant.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from services.foundation.scenario import load_scenario
from services.runner.config import PlannerMode, RunSettings
from services.runner.run import Run

SCENES = Path(__file__).parent / "scenes"
VARIANTS = sorted(SCENES.glob("dead_end_*.toml"))
"""The U scenes: ``dead_end_a`` (the default), ``_b`` (narrower, deeper, closer), ``_c``
(wide, shallow, thicker shelves)."""


def run(scene: Path, planner: PlannerMode, tmp: Path, max_time: float) -> dict[str, object]:
    out = tmp / f"{scene.stem}_{planner}"
    settings = RunSettings(scenario=str(scene), planner=planner, max_time=max_time, out=out)
    return Run(settings, progress=False).execute()


def inside_the_u(scene: Path) -> float:
    """Distance (m) from the back shelf's inner face to the goal: a robot farther from the
    goal than this has not got past the U's closed end."""
    scen = load_scenario(scene)
    back = scen.objects[scen.object_index("shelf_back")]
    inner_face = back.position[0] - back.size[0] / 2
    return scen.goal.position[0] - inner_face


def check_solved(s: dict[str, object]) -> None:
    assert s["reached_goal"], (s["end_reason"], s["final_distance_to_goal"])
    assert s["collisions"] == 0
    planner = s["planner"]
    assert isinstance(planner, dict) and planner["paths"].get("ok", 0) > 0


def check_fails(s: dict[str, object], scene: Path) -> None:
    # it fails: the run's progress rule ends it stuck, or it stands in the U until the time
    # limit (a recovery step out of a grown region restarts the progress window)
    assert not s["reached_goal"] and s["end_reason"] in ("stuck", "timeout")
    assert s["collisions"] == 0
    assert s["planner"] is None  # no planner in the stack
    statuses = s["qp_status"]
    assert isinstance(statuses, dict) and statuses.get("stuck", 0) > 0
    # it stands in the U: still farther from the goal than the back shelf's inner face
    dist = s["final_distance_to_goal"]
    assert isinstance(dist, float) and dist > inside_the_u(scene)


def test_the_variants_are_us_with_the_goal_behind() -> None:
    assert [v.stem for v in VARIANTS] == ["dead_end_a", "dead_end_b", "dead_end_c"]
    for v in VARIANTS:
        scen = load_scenario(v)
        assert scen.robot.start == (0.0, 0.0, 0.0) and scen.goal.position[1] == 0.0
        shelves = [o for o in scen.objects if o.name.startswith("shelf_")]
        assert {o.class_name for o in shelves} == {"drawer_static"}
        assert 2.0 < inside_the_u(v) < scen.goal.position[0]


def test_dead_end_is_solved_with_the_planner_and_not_without(tmp_path: Path) -> None:
    scene = VARIANTS[0]
    check_solved(run(scene, "on", tmp_path, 60.0))
    check_fails(run(scene, "off", tmp_path, 25.0), scene)


@pytest.mark.slow
@pytest.mark.parametrize("scene", VARIANTS[1:], ids=lambda v: v.stem)
def test_dead_end_variants(scene: Path, tmp_path: Path) -> None:
    check_solved(run(scene, "on", tmp_path, 60.0))
    check_fails(run(scene, "off", tmp_path, 30.0), scene)
