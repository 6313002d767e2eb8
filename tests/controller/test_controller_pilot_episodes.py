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

from services.runner.evaluation.config import EvaluationSettings
from services.runner.evaluation.episodes import plan
from services.runner.run import Run

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.slow
def test_dead_end_without_the_planner_no_longer_drives_into_the_drawer(tmp_path: Path) -> None:
    evaluation = EvaluationSettings(
        families=["dead_end"], controllers=["object-aware-local"], noise=["nominal"], out=tmp_path
    )
    scene = ROOT / "docs/evaluation/scenes/dead_end-0-0.toml"
    (episode,) = plan(evaluation, {"dead_end": [scene]})  # the run the evaluation makes of it
    assert episode.episode == "dead_end-0-0-object-aware-local-nominal-s0"
    assert (episode.gamma, episode.time_limit) == (0.03, 62.5)
    summary = Run(episode.run_settings(), progress=False).execute()
    assert summary["collisions"] == 0, summary["end_reason"]
    statuses = summary["qp_status"]
    assert isinstance(statuses, dict)
