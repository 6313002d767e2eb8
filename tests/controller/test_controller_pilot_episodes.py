"""The pilot evaluation's class-3 failure (docs/evaluation/README.md), replayed whole.

``dead_end-0-0-object-aware-local-nominal-s0``: without the planner the robot came up to the
dead end's wheeled drawer, the unsafe region grew over it and the slack QP drove it at
0.5 m/s through the region into the drawer (collision at t = 8.4 s, h = -1.17). With the
standstill replan, the first-step check and recovery it must not collide. Slow (a whole
lockstep stack, ~15-60 s of wall time); the unit tests are in test_controller_recovery.py.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from services.runner.config import RunSettings
from services.runner.evaluation.config import noise_sets
from services.runner.run import Run

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.slow
def test_dead_end_without_the_planner_no_longer_drives_into_the_drawer(tmp_path: Path) -> None:
    sets = noise_sets("nominal")
    extra = {
        "simulator": {"lockstep_timeout": 30.0},
        "controller": {"grid_wait": 30.0, "pose_timeout": 30.0, "grid_timeout": 60.0},
    }
    for service, values in extra.items():
        sets.setdefault(service, {}).update(values)
    settings = RunSettings(
        scenario=str(ROOT / "docs/evaluation/scenes/dead_end-0-0.toml"),
        map="semantic",
        controller="cbf",
        planner="off",
        gamma=0.03,
        seed=0,
        max_time=62.5,
        out=tmp_path / "run",
        set=sets,
    )
    summary = Run(settings, progress=False).execute()
    assert summary["collisions"] == 0, summary["end_reason"]
    statuses = summary["qp_status"]
    assert isinstance(statuses, dict)
