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

from services.runner.config import RunSets, RunSettings
from services.runner.run import Run
from services.runner.stack import available_services

# docs/math.md section 2, for one consistent (E[v] = 1) likely-static object, from its face:
THETA_ZERO, B, LAMBDA_C, CUTOFF = 0.15, 0.75, 3.0, 1.8
UNSAFE = THETA_ZERO + B / LAMBDA_C  # 0.40 m: h = 0, where the CBF keeps the robot's centre
CAUTIOUS = THETA_ZERO + (CUTOFF + B) / LAMBDA_C  # 1.00 m: beyond it h is cut off, no effect
RADIUS = 0.25  # m, the robot's disk
RES = 0.05  # m, the CBF grid: contours are placed to within one cell
SCENES = Path(__file__).parent / "scenes"


def cbf_clearance_bounds() -> tuple[float, float]:
    """The disk clearance to a consistent static object that the object-aware CBF allows:
    the centre outside the unsafe contour (E[v] <= 1 only moves it further out), and no
    reason to stay outside the cautious contour, where h is cut off."""
    return UNSAFE - RADIUS - RES, CAUTIOUS - RADIUS + RES


def h_at_robot(out: Path) -> list[float]:
    rows = csv.DictReader((out / "trajectory.csv").read_text().splitlines())
    return [float(r["h"]) for r in rows if r["h"]]


def test_corridor_reaches_the_goal_safely(tmp_path: Path) -> None:
    assert {"simulator", "perception", "mapper", "cbf", "controller"} <= available_services()
    run = Run(RunSettings(scenario="corridor", max_time=40.0, out=tmp_path), progress=False)
    s = run.execute()
    assert s["reached_goal"], s["end_reason"]
    assert s["collisions"] == 0
    # the drawer (likely-static, consistent) is passed outside its unsafe contour and
    # inside its cautious one (its face, 0.75 m from the straight path, is within it)
    low, high = cbf_clearance_bounds()
    assert low <= s["min_clearance"]["drawer"] <= high
    assert min(h_at_robot(tmp_path)) >= -0.05  # h >= 0 up to the linearisation
    assert min(v for k, v in s["min_clearance"].items() if k.startswith("wall")) > 0.5
    assert s["localisation_rmse"] < 0.05
    assert s["qp_status"].get("ok", 0) > 0.9 * s["commands"]
    assert s["latency_ms"]["median"] is not None
    for name in (
        "run.json",
        "trajectory.csv",
        "objects.csv",
        "top_down.png",
        "regions.png",
        "consistency.png",
        "stack.toml",
    ):
        assert (tmp_path / name).stat().st_size > 0, name
    rows = list(csv.DictReader((tmp_path / "trajectory.csv").read_text().splitlines()))
    assert len(rows) == s["frames"] and rows[-1]["status"] in ("ok", "slack", "goal_reached")
    assert json.loads((tmp_path / "run.json").read_text())["reached_goal"] is True
    objects = list(csv.DictReader((tmp_path / "objects.csv").read_text().splitlines()))
    drawer = [r for r in objects if r["class"] == "drawer_static"]
    assert drawer and float(drawer[-1]["consistency"]) > 0.95  # rises while it is watched
    # perceived, mapped and turned into a CBF, the consistent static drawer's unsafe
    # contour lies 0.40 m in front of its face (docs/math.md: theta_zero + b / lambda_c)
    z = np.load(tmp_path / "grid_final.npz")
    h, origin, res = z["h"], z["origin"], float(z["resolution"])
    ix = round((4.0 - origin[0]) / res)  # the column through the drawer's centre
    ys = origin[1] + res * np.arange(h.shape[0])
    sel = (ys > -0.3) & (ys < 0.75)  # the face is at y = 0.75
    col, yy = h[sel, ix], ys[sel]
    k = int(np.nonzero(np.diff(np.sign(col)))[0][0])
    y0 = yy[k] + res * col[k] / (col[k] - col[k + 1])
    assert 0.75 - y0 == pytest.approx(0.40, abs=res)


def test_a_drawer_by_the_straight_path_is_passed_outside_its_unsafe_contour(
    tmp_path: Path,
) -> None:
    """The drawer's face is 0.30 m from the straight path: a controller that ignored it
    would pass at 0.05 m disk clearance with h < 0 at the robot. The object-aware
    MPC-CBF keeps the centre outside the unsafe contour (0.40 m from the face) and, as
    nothing else pushes it, inside the cautious contour (1.00 m)."""
    low, high = cbf_clearance_bounds()
    face_to_path = 0.55 - 0.25  # the drawer's centre y minus half its depth, m
    ignoring = face_to_path - RADIUS
    assert ignoring < low  # the bound tells the two controllers apart
    ignoring_h = LAMBDA_C * (face_to_path - THETA_ZERO) - B
    assert ignoring_h < 0
    run = Run(
        RunSettings(scenario=str(SCENES / "drawer_by_the_path.toml"), max_time=40.0, out=tmp_path),
        progress=False,
    )
    s = run.execute()
    assert s["reached_goal"], s["end_reason"]
    assert s["collisions"] == 0
    assert low <= s["min_clearance"]["drawer"] <= high, s["min_clearance"]
    assert min(h_at_robot(tmp_path)) >= -0.05


def test_narrow_gap_object_aware_keeps_further_from_the_dynamic_drawer(tmp_path: Path) -> None:
    """The paper's real-robot experiment: object-aware MPC-CBF through a 2 m gap between a
    wheeled (likely-dynamic) drawer and a flat-base (likely-static) one, gamma_bar 0.03."""
    run = Run(
        RunSettings(scenario="narrow_gap", gamma=0.03, max_time=40.0, out=tmp_path), progress=False
    )
    s = run.execute()
    assert s["reached_goal"] and s["collisions"] == 0
    dynamic, static = s["min_clearance"]["drawer_left"], s["min_clearance"]["drawer_right"]
    assert dynamic > static + 0.08, (dynamic, static)  # 0.79 / 0.64 m here
    assert static > 0.3  # and not into the static drawer's unsafe band either


def test_lockstep_runs_repeat(tmp_path: Path) -> None:
    """Same scenario, settings and seed, run twice into the same folder: byte for byte the
    same trajectory.csv (the second run starts from an empty map, not from the first run's
    snapshot in that folder), and the same global paths (the planner is in the frame chain;
    6 s include an ``age`` replan). The lockstep waits are wall-time limits (the
    controller's grid_wait and path_wait, the simulator's lockstep_timeout); they are raised
    here so that a machine loaded by other work cannot turn a slow frame into a different
    (stopped) step."""
    out = tmp_path / "run"
    waits: RunSets = {
        "controller": {"grid_wait": 30.0, "path_wait": 30.0},
        "simulator": {"lockstep_timeout": 40.0},
    }
    settings = RunSettings(scenario="corridor", max_time=6.0, out=out, set=waits)
    texts = []
    planned = []
    for _ in range(2):
        Run(settings, progress=False).execute()
        texts.append((out / "trajectory.csv").read_bytes())
        planned.append(json.loads((out / "paths.json").read_text()))
        assert (out / "mapper_snapshot.msgpack").exists()  # the first run left its map
    assert len(texts[0].splitlines()) > 20
    assert texts[0] == texts[1]
    assert len(planned[0]) >= 2 and {p["reason"] for p in planned[0]} >= {"age"}
    assert planned[0] == planned[1]


@pytest.mark.slow
def test_experiment_set_reproduces_the_papers_findings(tmp_path: Path) -> None:
    """The four experiments of issue 8, with the paper's claims as assertions."""
    from services.cli import main

    assert main(["experiments", "--out", str(tmp_path)]) == 0
    assert (tmp_path / "report.md").stat().st_size > 0
    f = json.loads((tmp_path / "experiments.json").read_text())
    # 1. the static drawer's cautious region shrinks as E[v] rises, to docs/math.md's contours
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
    #    outlier: its removal and re-creation is checked on the paper's local controller,
    #    the run the experiment adds, and in the test below.)
    sc = f["4"]
    assert sc["reached"] and sc["collisions"] == 0 and sc["deviation"] > 0.15
    push = sc["push"]
    before = [r for r in sc["reach"] if r["t"] < push]
    after = [r for r in sc["reach"] if push <= r["t"] <= push + 1.0]
    assert min(r["consistency"] for r in after) < before[-1]["consistency"] - 0.2
    assert max(r["unsafe"] for r in after) > before[-1]["unsafe"] + 0.2
    # and the local run the experiment adds: removed and re-created at its new pose
    local = sc["local"]
    assert local["reached"] and local["collisions"] == 0 and len(local["ids"]) >= 2
    assert local["recreated_error"] < 0.1


@pytest.mark.slow
def test_scene_change_without_the_planner_removes_and_recreates_the_drawer(
    tmp_path: Path,
) -> None:
    """The paper's fourth finding with its local controller (``--planner off``): the shoved
    drawer is removed and re-created at its new pose; the robot goes on."""
    from services.cli import main

    assert main(["experiments", "--out", str(tmp_path), "--only", "4", "--planner", "off"]) == 0
    sc = json.loads((tmp_path / "experiments.json").read_text())["4"]
    assert sc["reached"] and sc["collisions"] == 0 and len(sc["ids"]) >= 2
    assert sc["recreated_error"] < 0.1 and sc["deviation"] > 0.15
