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
  killed or frozen service is down. The window ends at the service's first fresh output
  (its first publication after the fault, read from the record), not at its liveliness
  token: after SIGCONT its output can come before the token.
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
* planner (kill, freeze, delay): the planner is not on the safety path (the CBF rows are
  in the controller), so the robot keeps driving: the controller waits ``path_wait`` (here
  0.1 s, less than a forked planner's restart, which the default 0.5 s would bridge) for
  the frame's path once, then follows the goal (counted in its ``reference.goal`` and
  ``path_wait_timeouts``) until paths come again. Asserted: every step that moved the
  robot while the planner was down was an MPC answer (``ok``/``slack``/``stuck``) to the
  pose of that frame, and the controller says it fell back.
* kill simulator: the simulator is the world; a restarted one would start its scenario
  again from t = 0 while the rest of the stack keeps its state, so the run ends there as
  invalid: end_reason ``simulator_restarted``, ``valid`` false, the restarted simulator
  never resumed (one sequence of frames in the record), no collision, every service alive.

Realtime (``test_fault_realtime``, ``corridor``, every pipeline service x kill, freeze,
delay under ``@pytest.mark.slow``; one cheap case in ``make test``): the simulator steps on
its own clock with the newest command, so only timeouts stop the robot (the planner's
faults stop nothing: every step that moved the robot while it was down applied an MPC
answer published within ``command_timeout`` before it), and the speed rule
becomes the realtime rule of ``services.runner.faults``: every step that moved the robot
while the service was down (up to its first fresh output) started within the stop window
of the timeout that applies (``stop_window``: the controller's ``pose_timeout`` for
perception, ``grid_timeout`` for mapper and cbf, the simulator's ``command_timeout`` for
the controller; the settings' defaults) plus one step period (the command in flight)
after the injection. During
a delay every moving step applied an MPC answer (``ok``/``slack``) the controller had
published within ``command_timeout`` (plus one period) before it. The rest as in lockstep.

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
from typing import Any, Literal

import pytest

from services.controller.config import ControllerSettings
from services.foundation.registry import PIPELINE
from services.runner.config import FaultSpec, RunSettings
from services.runner.faults import (
    FaultEvent,
    Step,
    applied_steps,
    realtime_rule,
    steps_while_down,
    stop_window,
)
from services.runner.outputs import SIMULATOR_RESTARTED
from services.runner.record import CommandRow
from services.runner.run import Run
from services.simulator.config import SimulatorSettings

AT = 4.0  # s of simulation time: the robot is under way (scene_change: after the shove)
FREEZE_S = 3.0
DELAY_MS = 500
DELAY_S = 3.0
DT = 0.2  # the control period, s of simulation time
ACTIONS = ("kill", "freeze", "delay")
SCENARIOS = ("corridor", "scene_change")
DEFAULT = {
    ("corridor", "mapper", "kill"),
    ("corridor", "perception", "freeze"),
    ("corridor", "cbf", "delay"),
    ("corridor", "planner", "kill"),
}
PLANNER_PATH_WAIT = 0.1  # s of wall time; a replan here takes a few ms
REALTIME_DEFAULT = {("corridor", "perception", "freeze")}
CONTROLLER = ControllerSettings.model_fields
SIMULATOR = SimulatorSettings.model_fields
POSE_TIMEOUT = float(CONTROLLER["pose_timeout"].default)
GRID_TIMEOUT = float(CONTROLLER["grid_timeout"].default)
COMMAND_TIMEOUT = float(SIMULATOR["command_timeout"].default)
PERIOD = 1.0 / float(SIMULATOR["rate"].default)  # realtime step period, s of wall time


def spec(service: str, action: str) -> FaultSpec:
    extra: dict[str, Any] = {}
    if action == "freeze":
        extra = {"seconds": FREEZE_S}
    elif action == "delay":
        extra = {"ms": DELAY_MS, "seconds": DELAY_S}
    return FaultSpec.model_validate({"at": AT, "service": service, "action": action, **extra})


def cases(
    scenarios: tuple[str, ...] = SCENARIOS, default: set[tuple[str, str, str]] = DEFAULT
) -> Iterator[Any]:
    for scenario in scenarios:
        for service in PIPELINE:
            for action in ACTIONS:
                case = (scenario, service, action)
                name = "-".join(case)
                if case in default:
                    yield pytest.param(*case, id=name)
                # the whole matrix under the marker, so that `make test-slow` runs all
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
        "invalid_runs": sum(r.get("end_reason") == SIMULATOR_RESTARTED for r in rows),
        "speed_rule_violations": sum(r["speed_rule_ok"] is False for r in rows),
        "max_time_to_zero": max(
            (r["time_to_zero"] for r in rows if r["time_to_zero"] is not None), default=None
        ),
        "objects_lost": sum(r["objects_lost"] for r in rows),
        "records_dropped": sum(r["records_dropped"] for r in rows),
    }
    out = tmp_path_factory.getbasetemp() / "fault_matrix.json"
    out.write_text(json.dumps({"totals": totals, "cases": rows}, indent=2))


def max_collisions(run: Run) -> int:
    assert run.record is not None
    return max((r.collisions for r in run.record.truth), default=0)


def run_with_fault(
    scenario: str, service: str, action: str, out: Path, clock: Literal["lockstep", "realtime"]
) -> tuple[Run, dict[str, Any], dict[str, Any]]:
    """One run of ``scenario`` (60 s of sim time at most, 300 s of wall time) with the
    fault ``spec(service, action)``: the run, its summary and the fault's report."""
    settings = RunSettings(
        scenario=scenario,
        clock=clock,
        max_time=60.0,
        out=out,
        wall_timeout=300.0,
        faults=[spec(service, action)],
        # A killed planner is back (forked, after the 0.2 s backoff) within the default
        # path_wait of 0.5 s, which the controller would bridge: wait less, so the case
        # exercises the goal-directed fallback it is about.
        set={"controller": {"path_wait": PLANNER_PATH_WAIT}} if service == "planner" else {},
    )
    run = Run(settings, progress=False)
    s = run.execute()
    assert run.record is not None
    (f,) = s["faults"]
    return run, s, f


def matrix_row(
    run: Run, s: dict[str, Any], f: dict[str, Any], service: str, action: str
) -> dict[str, Any]:
    """The numbers of one case that both clocks report in the fault matrix
    (``survived`` is set once every check of the case has passed)."""
    return {
        "case": f"{run.settings.scenario}/{service}/{action}",
        "clock": run.settings.clock,
        "injected": f["injected"],
        "end_reason": s["end_reason"],
        "survived": False,
        "reached_goal": s["reached_goal"],
        "collisions": max_collisions(run),
        "restarts": s["services"][service]["restarts"],
        "steps_while_down": f["steps_while_down"],
        "window_seconds": f["window_seconds"],
        "recovery_seconds": f["recovery_seconds"],
        "time_to_goal": s["time_to_goal"],
        "objects_lost": len(f.get("library", {}).get("lost", [])),
        "records_dropped": s["recorder_dropped"],
    }


@pytest.mark.parametrize(("scenario", "service", "action"), list(cases()))
def test_fault(
    scenario: str, service: str, action: str, tmp_path: Path, matrix: list[dict[str, Any]]
) -> None:
    run, s, f = run_with_fault(scenario, service, action, tmp_path, "lockstep")
    services = s["services"]
    # the zero-step rule holds for the safety path, not for the planner (the robot drives
    # on toward the goal while it is down): not applicable there
    stops = action != "delay" and service != "planner"
    row = matrix_row(run, s, f, service, action) | {
        "speed_rule_ok": f["speed_rule_ok"] if stops else None,
        "time_to_zero": f["time_to_zero"] if stops else None,
        "library_restore": f.get("library"),
    }
    matrix.append(row)

    check_recovered(run, s, f, service, action, row["collisions"])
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
        assert lib["restored_frame_seq"] == -1  # the restored map, before any new frame
        behind = lib["frames_behind"]
        assert behind is not None and behind <= 1, lib  # at most the last frame's updates
        assert set(lib["lost"]) <= (set(lib["spawned_last"]) if behind else set()), lib
        assert all(
            o["observations_lost"] <= behind
            for o in lib["objects"]
            if o["observations_restored"] is not None
        ), lib["objects"]
        assert len(lib["restored"]) >= 1
    row["survived"] = True


def check_recovered(
    run: Run, s: dict[str, Any], f: dict[str, Any], service: str, action: str, collisions: int
) -> None:
    """What every fault case asserts, in either clock: injected, recovered, no collision,
    the goal reached in a valid run (a killed simulator: ended as restarted), nothing lost
    by the recorder, every service alive, restarted only where it was killed."""
    services = s["services"]
    assert f["injected"], f["error"]
    assert f["recovered"], f"{service} did not come back after {f['label']}"
    assert collisions == 0
    if (service, action) == ("simulator", "kill"):
        check_simulator_restarted(run, s)
    else:
        assert s["reached_goal"], s["end_reason"]
        assert s["valid"]
    assert s["recorder_dropped"] == 0
    assert set(services) == set(PIPELINE)
    assert all(v["alive"] for v in services.values()), services
    if action == "kill":
        assert services[service]["restarts"] >= 1
        assert f["pid_after"] != f["pid_before"]
    else:
        assert all(v["restarts"] == 0 for v in services.values()), services


def check_simulator_restarted(run: Run, s: dict[str, Any]) -> None:
    """A killed simulator ended the run as invalid, before its new world ran."""
    assert run.record is not None
    assert s["end_reason"] == SIMULATOR_RESTARTED and s["valid"] is False
    assert "restarted the simulator" in s["invalid_reason"]
    assert not s["reached_goal"] and s["time_to_goal"] is None
    seqs = [r.frame_seq for r in run.record.truth]
    assert seqs.count(0) == 1 and seqs == sorted(seqs)  # one world: never resumed
    assert s["sim_time"] >= AT
    assert any(e["kind"] == SIMULATOR_RESTARTED for e in run.record.events)


def check_delayed(counters: dict[str, int]) -> None:
    """The output delay was in force, and is off again."""
    assert counters.get("delayed", 0) >= 1 and counters.get("delay_ms") == 0


def moving_steps_while_down(run: Run, f: dict[str, Any]) -> list[Step]:
    """The steps applied while the fault of report ``f`` lasted that moved the robot (and
    there were steps applied then)."""
    assert run.record is not None
    ev = FaultEvent(
        spec(f["service"], f["action"]),
        injected_wall=f["injected_wall"],
        recovered_wall=f["recovered_wall"],
    )
    down = steps_while_down(ev, applied_steps(run.record.truth))
    assert down, "no step was applied during the fault"
    return [step for step in down if step.speed > 1e-6]


def drives_at(c: CommandRow, step: Step) -> bool:
    """Whether command ``c`` asks for the speed the robot moved at in ``step`` (1 mm/s)."""
    return abs(math.hypot(c.vx, c.vy) - step.speed) < 1e-3


def check_moves_are_answers(run: Run, f: dict[str, Any]) -> None:
    """While the fault lasted, the robot moved only on an MPC answer to the pose of the
    frame it was applied at."""
    assert run.record is not None
    for step in moving_steps_while_down(run, f):
        answers = [
            c
            for c in run.record.commands
            if c.frame_seq == step.frame_seq
            and c.status in ("ok", "slack", "stuck")
            and drives_at(c, step)
        ]
        assert answers, step


@pytest.mark.parametrize(
    ("scenario", "service", "action"), list(cases(("corridor",), REALTIME_DEFAULT))
)
def test_fault_realtime(
    scenario: str, service: str, action: str, tmp_path: Path, matrix: list[dict[str, Any]]
) -> None:
    """The same fault in ``--clock realtime``: the timeouts stop the robot."""
    run, s, f = run_with_fault(scenario, service, action, tmp_path, "realtime")
    assert run.record is not None
    services = s["services"]
    ev = FaultEvent(
        spec(service, action),
        injected_wall=f["injected_wall"],
        recovered_wall=f["recovered_wall"],
        fresh_wall=f["fresh_wall"],
    )
    if service == "planner":
        check_planner_realtime(run, s, f, action, matrix)
        return
    steps = applied_steps(run.record.truth)
    window = stop_window(service, POSE_TIMEOUT, GRID_TIMEOUT, COMMAND_TIMEOUT)
    rule = realtime_rule(ev, steps, window, PERIOD)
    row = matrix_row(run, s, f, service, action) | {
        "speed_rule_ok": rule.ok if action != "delay" else None,
        "time_to_zero": None,
        "stop_window": window if action != "delay" else None,
        "moving_steps_while_down": rule.moving,
        "last_moving_after": rule.last_moving if action != "delay" else None,
    }
    matrix.append(row)

    check_recovered(run, s, f, service, action, row["collisions"])
    if action in ("kill", "freeze"):
        assert f["fresh_wall"] is not None or (service, action) == ("simulator", "kill")
        assert rule.ok, (
            f"{rule.late} of {rule.moving} moving steps started later than "
            f"{rule.window:.2f} s after the fault (last {rule.last_moving} s)"
        )
    else:
        check_delay_realtime(run, f, services[service]["counters"])
    if (service, action) == ("mapper", "kill"):
        lib = f["library"]
        assert lib["restored_frame_seq"] == -1 and lib["lost"] == []
    row["survived"] = True


def check_planner_realtime(
    run: Run, s: dict[str, Any], f: dict[str, Any], action: str, matrix: list[dict[str, Any]]
) -> None:
    """A planner fault in realtime: no timeout stops the robot (the planner is not on the
    safety path), so every step that moved it while the planner was down applied an MPC
    answer (``ok``/``slack``/``stuck``) published within the command timeout before it."""
    row = matrix_row(run, s, f, "planner", action) | {
        "speed_rule_ok": None,
        "time_to_zero": None,
        "stop_window": None,
        "moving_steps_while_down": None,
        "last_moving_after": None,
    }
    matrix.append(row)
    check_recovered(run, s, f, "planner", action, row["collisions"])
    if action == "delay":
        check_delayed(s["services"]["planner"]["counters"])
    check_answers_realtime(run, f, ("ok", "slack", "stuck"))
    row["survived"] = True


def check_delay_realtime(run: Run, f: dict[str, Any], counters: dict[str, int]) -> None:
    """While the delay lasted, every step that moved the robot applied an MPC answer that
    the controller had published within the simulator's command timeout before it."""
    check_delayed(counters)
    check_answers_realtime(run, f, ("ok", "slack"))


def check_answers_realtime(run: Run, f: dict[str, Any], statuses: tuple[str, ...]) -> None:
    """Every step that moved the robot during the fault of ``f`` applied a command of one
    of ``statuses`` that the controller had published within the command timeout (plus
    one period) before it."""
    assert run.record is not None
    for step in moving_steps_while_down(run, f):
        answers = [
            c
            for c in run.record.commands
            if step.end_wall - COMMAND_TIMEOUT - PERIOD <= c.wall_time <= step.end_wall
            and c.status in statuses
            and drives_at(c, step)
        ]
        assert answers, step
