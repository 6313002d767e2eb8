"""A small evaluation end to end on a Dask LocalCluster: 1 vs 2 workers give the same
episode rows, every row agrees with its episode's own files, --resume gives the same table,
and nothing of the cluster listens beyond loopback."""

from __future__ import annotations

import csv
import itertools
import json
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest

from services.runner.evaluation.config import EvaluationSettings
from services.runner.evaluation.episodes import WALL_COLUMNS
from services.runner.evaluation.evaluate import evaluate, read_csv
from services.runner.evaluation.execute import dask_client
from tests.faults.test_security import is_loopback, listeners

ROOT = Path(__file__).resolve().parents[2]


def _settings(out: Path, workers: int, resume: bool = False) -> EvaluationSettings:
    return EvaluationSettings(
        families=["gap"],
        scenes_per_family=1,
        seed=0,
        controllers=["object-aware"],
        noise=["nominal", "high"],
        workers=workers,
        out=out,
        resume=resume,
        time_limit_factor=2.0,
    )


def _comparable(rows: list[dict[str, str]], out: Path) -> list[dict[str, str]]:
    return [
        {k: v.replace(str(out.resolve()), "OUT") for k, v in r.items() if k not in WALL_COLUMNS}
        for r in rows
    ]


def _check_row_against_files(row: dict[str, str], out: Path) -> None:
    folder = out / "episodes" / row["episode"]
    run = json.loads((folder / "run.json").read_text())
    with (folder / "trajectory.csv").open(newline="") as f:
        traj = list(csv.DictReader(f))
    assert traj, row["episode"]
    assert row["runner_end_reason"] == run["end_reason"]
    if run["end_reason"] in ("goal_reached", "collision"):
        assert row["end_reason"] == run["end_reason"]
    assert row["reached_goal"] == str(int(run["reached_goal"]))
    assert int(row["collisions"]) == int(traj[-1]["collisions"]) == run["collisions"]
    xy = [(float(t["x"]), float(t["y"])) for t in traj]
    length = sum(math.dist(a, b) for a, b in itertools.pairwise(xy))
    assert float(row["path_length"]) == pytest.approx(length, abs=0.01)
    if run["reached_goal"]:
        assert float(row["time_to_goal"]) == pytest.approx(run["time_to_goal"], abs=1e-4)
        assert float(row["path_efficiency"]) == pytest.approx(
            float(row["shortest_path"]) / length, abs=0.01
        )
    clear = [
        float(row[k])
        for k in ("min_clearance_static", "min_clearance_dynamic", "min_clearance_wall")
        if row[k] != ""
    ]
    assert min(clear) == pytest.approx(min(float(t["clearance"]) for t in traj), abs=2e-3)
    statuses = [t["status"] for t in traj]
    assert int(row["fallback_steps"]) == run["qp_status"].get("fallback", 0)
    assert int(row["fallback_steps"]) >= statuses.count("fallback")
    assert float(row["sim_time"]) == pytest.approx(float(traj[-1]["time"]), abs=1e-3)
    assert f"--out {folder.resolve()}" in row["command"]


@pytest.mark.parametrize("dashboard", [False, True])
def test_cluster_listens_on_loopback_only(dashboard: bool) -> None:
    with dask_client(2, None, dashboard=dashboard) as client:
        pids = list(client.run(os.getpid).values())
        assert len(pids) == 2
        for pid in [os.getpid(), *pids]:
            socks = listeners(pid)
            assert socks, pid
            for proto, addr in socks:
                assert is_loopback(addr), (pid, proto, addr)


@pytest.mark.timeout(1800)  # 4 episodes; a few minutes on a loaded 2-core machine
def test_small_evaluation_two_workers_equals_one(tmp_path: Path) -> None:
    a, b = tmp_path / "two", tmp_path / "one"
    summary = evaluate(_settings(a, 2))
    rows_a = read_csv(a / "episodes.csv")
    assert len(rows_a) == 2 and summary["episodes"] == 2
    assert summary["throughput"]["workers"] == 2
    assert summary["throughput"]["episodes_per_hour"] > 0
    assert {r["worker"] for r in rows_a} and all(r["end_reason"] != "error" for r in rows_a)
    for r in rows_a:
        _check_row_against_files(r, a)
        # an episode draws only the figure the report links, and only when it failed
        # (drawing is most of an episode's bookkeeping)
        figures = {p.name for p in (a / "episodes" / r["episode"]).glob("*.png")}
        assert figures == (set() if r["end_reason"] == "goal_reached" else {"top_down.png"})
    assert (a / "report.md").is_file() and (a / "figures" / "success.png").is_file()
    assert sorted(p.name for p in (a / "scenes").iterdir()) == ["gap-0-0.toml"]

    evaluate(_settings(b, 1))
    rows_b = read_csv(b / "episodes.csv")
    assert _comparable(rows_a, a) == _comparable(rows_b, b)

    # --resume on a finished evaluation runs nothing and gives the same table
    before = (a / "episodes.csv").read_text()
    s2 = evaluate(_settings(a, 2, resume=True))
    assert s2["throughput"]["episodes_run"] == 0
    assert (a / "episodes.csv").read_text() == before
    # (an interrupted evaluation resumed: tests/evaluation/test_evaluation_units.py)


@pytest.mark.slow
@pytest.mark.timeout(1800)
def test_the_command_column_reproduces_the_episode(tmp_path: Path) -> None:
    out = tmp_path / "ev"
    evaluate(_settings(out, 1).model_copy(update={"noise": ["high"]}))
    (row,) = read_csv(out / "episodes.csv")
    alone = tmp_path / "alone"
    cmd = row["command"].replace(str((out / "episodes" / row["episode"]).resolve()), str(alone))
    assert cmd.startswith("semnav run ")
    argv = [sys.executable, "-m", "services.cli", *cmd.split()[1:]]
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    subprocess.run(
        argv,
        check=False,
        env=env,
        cwd=ROOT,
        timeout=900,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    a = (out / "episodes" / row["episode"] / "trajectory.csv").read_text()
    assert (alone / "trajectory.csv").read_text() == a
