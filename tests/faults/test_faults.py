"""Fault injection on the whole stack in lockstep: kill, freeze and delay each service
mid-run; the robot never drives blind, the stack comes back, nothing is lost (issue 9).

Each case is one run (``services.runner``: the supervisor with simulator, perception,
mapper, cbf, planner and controller on free loopback ports) with one fault from
``RunSettings.faults``, injected through the supervisor's HTTP API once the simulation
time reaches ``AT``:

* ``kill``: SIGKILL; the supervisor's restart policy brings the service back.
* ``freeze``: SIGSTOP for ``FREEZE_S`` s of wall time, then SIGCONT.
* ``delay``: ``POST /services/{name}/delay?ms=DELAY_MS&seconds=DELAY_S``: the service's bus
  holds every message it publishes back by ``DELAY_MS`` ms (``services.bus.core``).

Every case asserts: no collision (over the whole record, also across a restarted
simulator); the run reaches the goal; every service is alive at the end; the fault was
injected and the service recovered (a killed one under a new pid, restarted by the
supervisor: ``restarts >= 1``); nothing the runner records was dropped. Per fault kind:

* kill and freeze, the speed rule. How it is read in lockstep: the simulation clock does
  not advance while the simulator waits for a command (up to its ``lockstep_timeout``,
  then it applies zero itself), so "within one control period" is counted in simulator
  steps, not seconds. The applied speed of a step is read from the simulator's truth (the
  distance between consecutive truth positions over dt = 0.2 s), whichever command or
  timeout produced it. Among the steps applied after the injection and before the service
  is back (``services.runner.faults``, module docstring), at most the first moves the
  robot (the command computed from the last fresh input: one control period), and
  every later one is zero: ``time_to_zero <= dt``, no nonzero command is applied while a
  killed or frozen service is down. The service being back (its liveliness token) comes
  before its first fresh output, so the checked window lies inside "until fresh input
  arrives".
* delay: the delay was in force (the service's ``delayed`` counter), and while it lasted
  the robot moved only on an MPC answer (``ok``/``slack``) to the pose of that very frame
  (lockstep pairing survives a slow service; a late grid makes a stop, see the
  controller's ``grid_wait``).
* planner (kill, freeze, delay): the planner is not on the safety path (the CBF rows are
  in the controller), so the robot keeps driving: the controller waits ``path_wait`` for
  the frame's path once, then follows the goal (counted in its ``reference.goal`` and
  ``path_wait_timeouts``) until paths come again. Asserted: every step that moved the
  robot while the planner was down was an MPC answer (``ok``/``slack``/``stuck``) to the
  pose of that frame, and the controller says it fell back.
* kill mapper: the first library after the restart is the restored snapshot
  (``frame_seq`` -1) with every object of the library it was written from (ids present
  before the kill reappear, none lost), at most ``FAULT_SNAPSHOT_EVERY`` frames old.
* kill simulator: the simulator is the world; a restarted one starts its scenario again
  from t = 0 (the robot back at the start), and the run still reaches the goal.

The default run (``make test``) has one case per fault kind on ``corridor`` (kill mapper,
freeze perception, delay cbf, about 15 s of wall time each) and kill planner. The full
matrix, 6 services x 3 faults x 2 scenarios (``corridor``, ``scene_change``) = 36 runs, is behind
``@pytest.mark.slow`` (``make test-slow``, about 7 min). A module fixture writes the
figures of whatever ran to ``<basetemp>/fault_matrix.json`` (README, "Reliability").
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from services.runner.config import FaultSpec, RunSettings
from services.runner.node import Run
from services.runner.stack import FAULT_SNAPSHOT_EVERY, PIPELINE

AT = 4.0  # s of simulation time: the robot is under way (scene_change: after the shove)
FREEZE_S = 3.0
DELAY_MS = 500
DELAY_S = 3.0
DT = 0.2  # the control period, s of simulation time
ACTIONS = ("kill", "freeze", "delay")
SCENARIOS = ("corridor", "scene_change")
DEFAULT = {("corridor", "mapper", "kill"), ("corridor", "perception", "freeze"),
           ("corridor", "cbf", "delay"), ("corridor", "planner", "kill")}


def spec(service: str, action: str) -> FaultSpec:
    extra: dict[str, Any] = {}
    if action == "freeze":
        extra = {"seconds": FREEZE_S}
    elif action == "delay":
        extra = {"ms": DELAY_MS, "seconds": DELAY_S}
    return FaultSpec.model_validate({"at": AT, "service": service, "action": action, **extra})


def cases() -> Iterator[Any]:
    for scenario in SCENARIOS:
        for service in PIPELINE:
            for action in ACTIONS:
                case = (scenario, service, action)
                name = "-".join(case)
                if case in DEFAULT:
                    yield pytest.param(*case, id=name)
                # the whole matrix under the marker, so that `make test-slow` runs all 36
                yield pytest.param(*case, id=f"{name}-matrix", marks=pytest.mark.slow)


@pytest.fixture(scope="module")
def matrix(tmp_path_factory: pytest.TempPathFactory) -> Iterator[list[dict[str, Any]]]:
    """Collects one row per case; written as fault_matrix.json into pytest's basetemp."""
    rows: list[dict[str, Any]] = []
    yield rows
    if not rows:
        return
    totals = {
        "runs": len(rows),
        "faults_injected": sum(r["injected"] for r in rows),
        "faults_survived": sum(r["survived"] for r in rows),
        "reached_goal": sum(r["reached_goal"] for r in rows),
        "collisions": sum(r["collisions"] for r in rows),
        "restarts": sum(r["restarts"] for r in rows),
        "speed_rule_violations": sum(r["speed_rule_ok"] is False for r in rows),
        "max_time_to_zero": max((r["time_to_zero"] for r in rows
                                 if r["time_to_zero"] is not None), default=None),
        "objects_lost": sum(r["objects_lost"] for r in rows),
        "records_dropped": sum(r["records_dropped"] for r in rows),
    }
    out = tmp_path_factory.getbasetemp() / "fault_matrix.json"
    out.write_text(json.dumps({"totals": totals, "cases": rows}, indent=2))


def max_collisions(run: Run) -> int:
    assert run.record is not None
    return max((r.collisions for r in run.record.truth), default=0)


@pytest.mark.parametrize(("scenario", "service", "action"), list(cases()))
def test_fault(scenario: str, service: str, action: str, tmp_path: Path,
               matrix: list[dict[str, Any]]) -> None:
    run = Run(RunSettings(scenario=scenario, max_time=60.0, out=tmp_path, wall_timeout=300.0,
                          faults=[spec(service, action)]), progress=False)
    s = run.execute()
    assert run.record is not None
    (f,) = s["faults"]
    services = s["services"]
    stops = action != "delay" and service != "planner"
    row = {"case": f"{scenario}/{service}/{action}", "injected": f["injected"],
           "survived": False, "reached_goal": s["reached_goal"],
           "collisions": max_collisions(run), "restarts": services[service]["restarts"],
           # the zero-step rule holds for the safety path, not for the planner (the robot
           # drives on toward the goal while it is down): not applicable there
           "speed_rule_ok": f["speed_rule_ok"] if stops else None,
           "time_to_zero": f["time_to_zero"] if stops else None,
           "steps_while_down": f["steps_while_down"],
           "recovery_seconds": f["recovery_seconds"], "time_to_goal": s["time_to_goal"],
           "objects_lost": len(f.get("library", {}).get("lost", [])),
           "records_dropped": s["recorder_dropped"]}
    matrix.append(row)

    assert f["injected"], f["error"]
    assert f["recovered"], f"{service} did not come back after {f['label']}"
    assert row["collisions"] == 0
    assert s["reached_goal"], s["end_reason"]
    assert s["recorder_dropped"] == 0
    assert set(services) == set(PIPELINE)
    assert all(v["alive"] for v in services.values()), services
    if action == "kill":
        assert services[service]["restarts"] >= 1
        assert f["pid_after"] != f["pid_before"]
    else:
        assert all(v["restarts"] == 0 for v in services.values()), services
    if service == "planner":
        if action == "delay":
            check_delayed(services[service]["counters"])
        check_moves_are_answers(run, f)
        ctl = services["controller"]["counters"]
        assert ctl.get("reference.goal", 0) >= 1 and ctl.get("path_wait_timeouts", 0) >= 1, ctl
        assert ctl.get("reference.path", 0) >= 1
    elif action in ("kill", "freeze"):
        assert f["speed_rule_ok"], (f["steps_while_down"], f["moving_steps_while_down"])
        assert f["time_to_zero"] is None or f["time_to_zero"] <= DT + 1e-9
    else:
        check_delayed(services[service]["counters"])
        check_moves_are_answers(run, f)
    if (service, action) == ("mapper", "kill"):
        lib = f["library"]
        assert lib["restored_frame_seq"] == -1  # the snapshot, before any new frame
        assert lib["snapshot"] is not None and lib["restored"] == lib["snapshot"]
        assert lib["lost"] == [] and len(lib["restored"]) >= 1
        assert lib["stamp_gap"] <= FAULT_SNAPSHOT_EVERY * DT + 1e-9
    if (service, action) == ("simulator", "kill"):
        seqs = [r.frame_seq for r in run.record.truth]
        assert seqs.count(0) == 2  # the restarted simulator started its scenario again
    row["survived"] = True


def check_delayed(counters: dict[str, int]) -> None:
    """The output delay was in force, and is off again."""
    assert counters.get("delayed", 0) >= 1 and counters.get("delay_ms") == 0


def check_moves_are_answers(run: Run, f: dict[str, Any]) -> None:
    """While the fault lasted, the robot moved only on an MPC answer to the pose of the
    frame it was applied at."""
    from services.runner.faults import FaultEvent, applied_steps, steps_while_down

    assert run.record is not None
    ev = FaultEvent(spec(f["service"], f["action"]), injected_wall=f["injected_wall"],
                    recovered_wall=f["recovered_wall"])
    down = steps_while_down(ev, applied_steps(run.record.truth))
    assert down, "no step was applied during the fault"
    for step in down:
        if step.speed > 1e-6:
            answers = [c for c in run.record.commands if c.frame_seq == step.frame_seq
                       and c.status in ("ok", "slack", "stuck")
                       and abs(math.hypot(c.vx, c.vy) - step.speed) < 1e-3]
            assert answers, step
