"""The whole stack of separate processes drives the robot through a scene (issue 8).

Each run starts the supervisor with the closed loop (simulator, perception, mapper, cbf,
controller) on free loopback ports in lockstep, sends the scenario's goal, records, and
writes the run's results. The paper's full experiment set is behind the ``slow`` marker
(``make test-slow``).
"""

from __future__ import annotations

import csv
import itertools
import json
from pathlib import Path

import numpy as np
import pytest

from services.runner.config import RunSettings
from services.runner.node import Run, available_services


def test_corridor_reaches_the_goal_safely(tmp_path: Path) -> None:
    assert {"simulator", "perception", "mapper", "cbf", "controller"} <= available_services()
    run = Run(RunSettings(scenario="corridor", max_time=40.0, out=tmp_path), progress=False)
    s = run.execute()
    assert s["reached_goal"], s["end_reason"]
    assert s["collisions"] == 0
    # the drawer (likely-static, consistent) is passed outside its unsafe band
    assert 0.15 < s["min_clearance"]["drawer"] < 1.0
    assert min(v for k, v in s["min_clearance"].items() if k.startswith("wall")) > 0.5
    assert s["localisation_rmse"] < 0.05
    assert s["qp_status"].get("ok", 0) > 0.9 * s["commands"]
    assert s["latency_ms"]["median"] is not None
    for name in ("run.json", "trajectory.csv", "objects.csv", "top_down.png", "regions.png",
                 "consistency.png", "stack.toml"):
        assert (tmp_path / name).stat().st_size > 0, name
    rows = list(csv.DictReader((tmp_path / "trajectory.csv").read_text().splitlines()))
    assert len(rows) == s["frames"] and rows[-1]["status"] in ("ok", "slack", "goal_reached")
    assert json.loads((tmp_path / "run.json").read_text())["reached_goal"] is True
    objects = list(csv.DictReader((tmp_path / "objects.csv").read_text().splitlines()))
    drawer = [r for r in objects if r["class"] == "drawer_static"]
    assert drawer and float(drawer[-1]["consistency"]) > 0.95  # rises while it is watched
    # perceived, mapped and turned into a CBF, the consistent static drawer's unsafe
    # contour lies 0.40 m in front of its face (MATH.md: theta_zero + b / lambda_c)
    z = np.load(tmp_path / "grid_final.npz")
    h, origin, res = z["h"], z["origin"], float(z["resolution"])
    ix = round((4.0 - origin[0]) / res)  # the column through the drawer's centre
    ys = origin[1] + res * np.arange(h.shape[0])
    sel = (ys > -0.3) & (ys < 0.75)  # the face is at y = 0.75
    col, yy = h[sel, ix], ys[sel]
    k = int(np.nonzero(np.diff(np.sign(col)))[0][0])
    y0 = yy[k] + res * col[k] / (col[k] - col[k + 1])
    assert 0.75 - y0 == pytest.approx(0.40, abs=res)


def test_narrow_gap_object_aware_keeps_further_from_the_dynamic_drawer(tmp_path: Path) -> None:
    """The paper's real-robot experiment: object-aware MPC-CBF through a 2 m gap between a
    wheeled (likely-dynamic) drawer and a flat-base (likely-static) one, gamma_bar 0.03."""
    run = Run(RunSettings(scenario="narrow_gap", gamma=0.03, max_time=40.0, out=tmp_path),
              progress=False)
    s = run.execute()
    assert s["reached_goal"] and s["collisions"] == 0
    dynamic, static = s["min_clearance"]["drawer_left"], s["min_clearance"]["drawer_right"]
    assert dynamic > static + 0.08, (dynamic, static)  # 0.79 / 0.64 m here
    assert static > 0.3  # and not into the static drawer's unsafe band either


def test_lockstep_runs_repeat(tmp_path: Path) -> None:
    """Same scenario, settings and seed: the same trajectory, frame by frame, and the same
    global paths (the planner is in the frame chain; 6 s include an ``age`` replan)."""
    paths = []
    planned = []
    for k in range(2):
        out = tmp_path / f"r{k}"
        Run(RunSettings(scenario="corridor", max_time=6.0, out=out), progress=False).execute()
        rows = (out / "trajectory.csv").read_text().splitlines()
        paths.append([r.split(",")[:5] for r in rows])
        planned.append(json.loads((out / "paths.json").read_text()))
    assert len(paths[0]) > 20
    assert paths[0] == paths[1]
    assert len(planned[0]) >= 2 and {p["reason"] for p in planned[0]} >= {"age"}
    assert planned[0] == planned[1]


@pytest.mark.slow
def test_experiment_set_reproduces_the_papers_findings(tmp_path: Path) -> None:
    """The four experiments of issue 8, with the paper's claims as assertions."""
    from services.cli import main

    assert main(["experiments", "--out", str(tmp_path)]) == 0
    assert (tmp_path / "report.md").stat().st_size > 0
    f = json.loads((tmp_path / "experiments.json").read_text())
    # 1. the static drawer's cautious region shrinks as E[v] rises, to MATH.md's contours
    #    (0.40 m / 1.00 m at E[v] = 1; early on the face toward the path is not mapped yet,
    #    so the first unsafe reach is short); labelled likely-dynamic the unsafe region is
    #    larger (0.15 + lambda_s b / (lambda_c E[v])) while the band keeps its width
    st, dy = f["1"]["static"], f["1"]["dynamic"]
    assert st[0]["consistency"] < st[-1]["consistency"] and st[-1]["consistency"] > 0.95
    assert st[-1]["cautious"] < st[0]["cautious"]
    assert st[-1]["unsafe"] == pytest.approx(0.40, abs=0.05)
    assert st[-1]["cautious"] == pytest.approx(1.00, abs=0.07)
    ev = dy[-1]["consistency"]
    assert dy[-1]["unsafe"] == pytest.approx(0.15 + 2.0 * 0.75 / (3.0 * ev), abs=0.05)
    band = [r["cautious"] - r["unsafe"] for r in (st[-1], dy[-1])]
    assert abs(band[0] - band[1]) < 0.1
    # 2. smaller gamma_bar is more conservative (never closer to the drawer)
    clear = [f["2"][g]["drawer"] for g in ("0.03", "0.1", "0.3", "1.0")]
    assert all(a >= b - 0.01 for a, b in itertools.pairwise(clear))
    assert clear[0] > clear[-1]
    # 3. object-aware passes closer to the likely-static drawer; naive takes the middle
    aware, naive = f["3"]["semantic_cbf"], f["3"]["geometric_cbf"]
    assert aware["dynamic"] > aware["static"] + 0.08
    assert abs(naive["dynamic"] - naive["static"]) < 0.05
    assert all(c["collisions"] == 0 for c in f["3"].values())
    # 4. with the planner (the default): the shove makes the drawer inconsistent and its
    #    unsafe region grows; the robot goes on round it. (The planner's replan turns the
    #    robot, and its camera, away at once, so the drawer leaves the view before a second
    #    outlier: its removal and re-creation is checked on the paper's local controller in
    #    the test below.)
    sc = f["4"]
    assert sc["reached"] and sc["collisions"] == 0 and sc["deviation"] > 0.15
    push = sc["push"]
    before = [r for r in sc["reach"] if r["t"] < push]
    after = [r for r in sc["reach"] if push <= r["t"] <= push + 1.0]
    assert min(r["consistency"] for r in after) < before[-1]["consistency"] - 0.2
    assert max(r["unsafe"] for r in after) > before[-1]["unsafe"] + 0.2


@pytest.mark.slow
def test_scene_change_without_the_planner_removes_and_recreates_the_drawer(
    tmp_path: Path,
) -> None:
    """The paper's fourth finding with its local controller (``--planner off``): the shoved
    drawer is removed and re-created at its new pose; the robot goes on."""
    from services.cli import main

    assert main(["experiments", "--out", str(tmp_path), "--only", "4",
                 "--planner", "off"]) == 0
    sc = json.loads((tmp_path / "experiments.json").read_text())["4"]
    assert sc["reached"] and sc["collisions"] == 0 and len(sc["ids"]) >= 2
    assert sc["recreated_error"] < 0.1 and sc["deviation"] > 0.15
