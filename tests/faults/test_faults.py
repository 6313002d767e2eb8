"""Fault injection on the whole stack in lockstep: kill, freeze and delay each service
mid-run; the robot never drives blind, the stack comes back, nothing is lost (issue 9).

Each case is one run (``services.runner``: the supervisor with simulator, perception,
mapper, cbf and controller on free loopback ports) with one fault from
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
* kill mapper, at the default snapshot settings (a whole snapshot every 50 frames, the
  journal in between): the first library after the restart is the restored one
  (``frame_seq`` -1) and it is at most one frame behind the last library published before
  the kill; no object of that library is missing but one spawned by that very frame, and
  no object lost more observations than the frames it is behind. run.json's fault report
  (and fault_matrix.json) lists, per object, the observations and the E[v] change.
* kill simulator: the simulator is the world; a restarted one starts its scenario again
  from t = 0 (the robot back at the start), and the run still reaches the goal.

The default run (``make test``) has one case per fault kind on ``corridor`` (kill mapper,
freeze perception, delay cbf, about 15 s of wall time each). The full matrix, 5 services x
3 faults x 2 scenarios (``corridor``, ``scene_change``) = 30 runs, is behind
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
from services.runner.stack import PIPELINE

AT = 4.0  # s of simulation time: the robot is under way (scene_change: after the shove)
FREEZE_S = 3.0
DELAY_MS = 500
DELAY_S = 3.0
DT = 0.2  # the control period, s of simulation time
ACTIONS = ("kill", "freeze", "delay")
SCENARIOS = ("corridor", "scene_change")
DEFAULT = {("corridor", "mapper", "kill"), ("corridor", "perception", "freeze"),
           ("corridor", "cbf", "delay")}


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
                # the whole matrix under the marker, so that `make test-slow` runs all 30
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
    row = {"case": f"{scenario}/{service}/{action}", "injected": f["injected"],
           "survived": False, "reached_goal": s["reached_goal"],
           "collisions": max_collisions(run), "restarts": services[service]["restarts"],
           "speed_rule_ok": f["speed_rule_ok"] if action != "delay" else None,
           "time_to_zero": f["time_to_zero"] if action != "delay" else None,
           "steps_while_down": f["steps_while_down"],
           "recovery_seconds": f["recovery_seconds"], "time_to_goal": s["time_to_goal"],
           "objects_lost": len(f.get("library", {}).get("lost", [])),
           "library_restore": f.get("library"),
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
    if action in ("kill", "freeze"):
        assert f["speed_rule_ok"], (f["steps_while_down"], f["moving_steps_while_down"])
        assert f["time_to_zero"] is None or f["time_to_zero"] <= DT + 1e-9
    else:
        check_delay(run, f, services[service]["counters"])
    if (service, action) == ("mapper", "kill"):
        lib = f["library"]
        assert lib["restored_frame_seq"] == -1  # the restored map, before any new frame
        behind = lib["frames_behind"]
        assert behind is not None and behind <= 1, lib  # at most the last frame's updates
        assert set(lib["lost"]) <= (set(lib["spawned_last"]) if behind else set()), lib
        assert all(o["observations_lost"] <= behind for o in lib["objects"]
                   if o["observations_restored"] is not None), lib["objects"]
        assert len(lib["restored"]) >= 1
    if (service, action) == ("simulator", "kill"):
        seqs = [r.frame_seq for r in run.record.truth]
        assert seqs.count(0) == 2  # the restarted simulator started its scenario again
    row["survived"] = True


def check_delay(run: Run, f: dict[str, Any], counters: dict[str, int]) -> None:
    """While the output delay lasted, the robot moved only on an MPC answer to the pose
    of the frame it was applied at."""
    from services.runner.faults import FaultEvent, applied_steps, steps_while_down

    assert counters.get("delayed", 0) >= 1 and counters.get("delay_ms") == 0
    assert run.record is not None
    ev = FaultEvent(spec(f["service"], "delay"), injected_wall=f["injected_wall"],
                    recovered_wall=f["recovered_wall"])
    down = steps_while_down(ev, applied_steps(run.record.truth))
    assert down, "no step was applied during the delay"
    for step in down:
        if step.speed > 1e-6:
            answers = [c for c in run.record.commands if c.frame_seq == step.frame_seq
                       and c.status in ("ok", "slack")
                       and abs(math.hypot(c.vx, c.vy) - step.speed) < 1e-3]
            assert answers, step
