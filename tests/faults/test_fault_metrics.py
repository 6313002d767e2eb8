"""Fault bookkeeping and metrics on synthetic records (no stack): applied speeds from the
truth, the speed rule of a fault, the restored mapper library, the schedule and the spec."""

from __future__ import annotations

import tomllib
from pathlib import Path

import pytest
from pydantic import ValidationError

from services.foundation.scenario import load_scenario
from services.runner.config import FaultSpec, RunSettings
from services.runner.faults import (
    FaultEvent,
    FaultSchedule,
    applied_steps,
    fault_report,
    first_output_after,
    output_walls,
    realtime_rule,
    sim_time_at,
    sim_time_before,
    speed_rule,
    steps_while_down,
    stop_window,
)
from services.runner.record import LibraryRow, PoseRow, RunRecord, TruthRow
from services.runner.restore import library_restore
from services.runner.stack import map_identity, stack_toml
from tests.runner.rows import command_row, truth_row

DT = 0.2
KILL = FaultSpec(at=2.0, service="perception", action="kill")


def truth(
    moves: list[float], wall0: float = 100.0, wall_step: float = 0.1, seq0: int = 0, t0: float = 0.0
) -> list[TruthRow]:
    """Frames every DT s of sim time and wall_step s of wall time; step k moves the robot
    by moves[k] m along x."""
    rows, x = [], 0.0
    for k in range(len(moves) + 1):
        rows.append(truth_row(t0 + DT * k, seq0 + k, wall0 + wall_step * k, x=x))
        if k < len(moves):
            x += moves[k]
    return rows


def injected(spec: FaultSpec, wall: float, sim: float, recovered: float | None) -> FaultEvent:
    return FaultEvent(
        spec,
        injected_wall=wall,
        injected_sim=sim,
        injected_frame=round(sim / DT),
        recovered_wall=recovered,
    )


def test_applied_speed_is_read_from_consecutive_truths_and_not_across_a_restart() -> None:
    rows = truth([0.1, 0.05, 0.0]) + truth([0.1], wall0=200.0)  # a restarted simulator
    steps = applied_steps(rows)
    assert [s.frame_seq for s in steps] == [0, 1, 2, 0]
    assert [s.speed for s in steps] == pytest.approx([0.5, 0.25, 0.0, 0.5])
    assert [s.t for s in steps] == pytest.approx([0.0, 0.2, 0.4, 0.0])
    assert steps[1].end_wall == pytest.approx(100.2)


def test_one_step_at_the_old_velocity_then_zero_keeps_the_rule() -> None:
    # 0.5 m/s up to frame 10 (t = 2.0, wall 101.0); the fault lands at wall 101.05; the
    # step from frame 10 still moves (the command in flight), then every step is zero
    # until the service is back at wall 101.75, then it drives again
    rows = truth([0.1] * 11 + [0.0] * 6 + [0.1] * 3)
    ev = injected(KILL, 101.05, 2.0, 101.75)
    rule = speed_rule(ev, applied_steps(rows))
    assert (rule.steps, rule.moving, rule.ok) == (7, 1, True)
    assert rule.time_to_zero == pytest.approx(DT)
    down = steps_while_down(ev, applied_steps(rows))
    assert [s.frame_seq for s in down] == list(range(10, 17))


def test_time_to_zero_counts_from_the_frame_the_fault_landed_at() -> None:
    # the runner asked at sim 2.0 (frame 10) but the API acknowledged at wall 101.15, after
    # frame 11 (t = 2.2) was out: steps 10 and 11 moved, step 10 before the fault landed
    rows = truth([0.1] * 12 + [0.0] * 5)
    ev = injected(KILL, 101.15, 2.0, 101.65)
    landed = sim_time_before(rows, ev.injected_wall or 0.0)
    assert landed == pytest.approx(2.2)
    rule = speed_rule(ev, applied_steps(rows), landed)
    assert (rule.steps, rule.moving, rule.ok) == (5, 1, True)
    assert rule.time_to_zero == pytest.approx(DT)
    assert speed_rule(ev, applied_steps(rows)).time_to_zero == pytest.approx(2 * DT)
    report = fault_report(ev, rows, [])
    assert report["injected_sim"] == pytest.approx(2.2) and report["requested_sim"] == 2.0
    assert report["time_to_zero"] == pytest.approx(DT) and report["speed_rule_ok"]
    assert sim_time_before(rows, 50.0) is None


def test_driving_on_after_the_fault_breaks_the_rule() -> None:
    rows = truth([0.1] * 13 + [0.0] * 4)  # two more moving steps after the first
    rule = speed_rule(injected(KILL, 101.05, 2.0, 101.75), applied_steps(rows))
    assert (rule.moving, rule.ok) == (3, False)
    assert rule.time_to_zero == pytest.approx(3 * DT)


def test_a_late_moving_step_breaks_the_rule_even_after_zeros() -> None:
    moves = [0.1] * 10 + [0.0] * 3 + [0.1] + [0.0] * 3
    rule = speed_rule(injected(KILL, 101.05, 2.0, 101.75), applied_steps(truth(moves)))
    assert (rule.moving, rule.ok) == (1, False)  # one moving step, but not the first
    assert rule.time_to_zero == pytest.approx(0.0)


def test_without_recovery_the_window_runs_to_the_end_and_without_steps_is_empty() -> None:
    rows = truth([0.1] * 11 + [0.0] * 20)
    rule = speed_rule(injected(KILL, 101.05, 2.0, None), applied_steps(rows))
    assert (rule.steps, rule.moving, rule.ok) == (21, 1, True)
    # a killed simulator: no step at all while it is down
    rule = speed_rule(injected(KILL, 200.0, 2.0, 205.0), applied_steps(rows))
    assert (rule.steps, rule.moving, rule.time_to_zero, rule.ok) == (0, 0, None, True)
    assert speed_rule(FaultEvent(KILL), applied_steps(rows)).steps == 0  # never injected


def test_the_window_ends_at_the_first_fresh_output_not_at_the_token() -> None:
    # a frozen controller, SIGCONT at wall 101.55: its first command comes at 101.6 and the
    # robot drives from frame 16 on, its liveliness token only at 102.0. Counted to the
    # token, the moving steps after its fresh output would break the rule; the window
    # ends at the fresh output
    rows = truth([0.1] * 11 + [0.0] * 5 + [0.1] * 6)
    freeze = FaultSpec(at=2.0, service="controller", action="freeze", seconds=0.5)
    ev = FaultEvent(
        freeze, injected_wall=101.05, injected_sim=2.0, injected_frame=10, recovered_wall=102.0
    )
    assert not speed_rule(ev, applied_steps(rows)).ok
    commands = [
        command_row(0.2 * k, k, w, vx=0.5)
        for k, w in enumerate([100.0, 100.5, 101.0, 101.6, 101.7])
    ]
    rec = RunRecord(robot_radius=0.25, goal=(8.0, 0.0), truth=rows, commands=commands)
    ev.fresh_wall = first_output_after(output_walls("controller", rec), ev.injected_wall)
    assert ev.fresh_wall == pytest.approx(101.6)
    rule = speed_rule(ev, applied_steps(rows))
    assert (rule.steps, rule.moving, rule.ok) == (6, 1, True)
    report = fault_report(ev, rows, [])
    assert report["window_seconds"] == pytest.approx(0.55)
    assert report["recovery_seconds"] == pytest.approx(0.95)
    # no fresh output (the run ended first): the token, then the end of the record
    assert first_output_after(output_walls("controller", rec), 102.0) is None
    assert first_output_after(None, 101.0) is None


def test_output_walls_are_what_each_service_publishes() -> None:
    rec = RunRecord(
        robot_radius=0.25,
        goal=(0.0, 0.0),
        truth=truth([0.0], wall0=1.0),
        poses=[PoseRow(t=0.0, frame_seq=0, x=0, y=0, theta=0, wall_time=2.0)],
        libraries=[LibraryRow(t=0.0, frame_seq=0, wall_time=3.0, source="mapper", ids=(1,))],
        grid_walls={0: 4.0, 1: 4.5},
    )
    assert output_walls("simulator", rec) == pytest.approx([1.0, 1.1])
    assert output_walls("perception", rec) == [2.0]
    assert output_walls("mapper", rec) == [3.0]
    assert output_walls("cbf", rec) == [4.0, 4.5]
    assert output_walls("controller", rec) == []
    assert output_walls("dashboard", rec) is None


def test_the_realtime_stop_window_comes_from_the_timeout_that_stops_each_fault() -> None:
    assert stop_window("simulator", 0.5, 3.0, 0.4) == 0.0
    assert stop_window("perception", 0.5, 3.0, 0.4) == 0.4
    assert stop_window("perception", 0.3, 3.0, 0.4) == 0.3
    assert stop_window("mapper", 0.5, 3.0, 0.4) == 3.0
    assert stop_window("cbf", 0.5, 2.0, 0.4) == 2.0
    assert stop_window("controller", 0.5, 3.0, 0.7) == 0.7
    with pytest.raises(ValueError, match="dashboard"):
        stop_window("dashboard", 0.5, 3.0, 0.5)


def test_the_realtime_rule_allows_motion_within_the_window_only() -> None:
    # realtime: wall time follows sim time; fault at wall 102.05 (just after frame 10)
    rows = truth([0.1] * 13 + [0.0] * 10, wall_step=DT)
    ev = injected(KILL, 102.05, 2.0, 104.0)
    # three moving steps end after the fault, the last one starting at wall 102.4: 0.35 s
    rule = realtime_rule(ev, applied_steps(rows), stop_after=0.5, period=DT)
    assert (rule.moving, rule.late, rule.ok) == (3, 0, True)
    assert rule.window == pytest.approx(0.7) and rule.last_moving == pytest.approx(0.35)
    rule = realtime_rule(ev, applied_steps(rows), stop_after=0.1, period=DT)
    assert (rule.moving, rule.late, rule.ok) == (3, 1, False)
    # a step moving after the window, even after zeros, breaks it
    moves = [0.1] * 11 + [0.0] * 5 + [0.1] + [0.0] * 5
    rule = realtime_rule(ev, applied_steps(truth(moves, wall_step=DT)), 0.5, DT)
    assert (rule.moving, rule.late, rule.ok) == (2, 1, False)


def test_sim_time_at_a_wall_time() -> None:
    rows = truth([0.1] * 5)
    assert sim_time_at(rows, 100.25) == pytest.approx(0.6)
    assert sim_time_at(rows, 50.0) == pytest.approx(0.0)
    assert sim_time_at(rows, 101.0) is None


MAPPER_KILL = FaultSpec(at=2.0, service="mapper", action="kill")


def lib(t: float, seq: int, wall: float, ids: tuple[int, ...], n: int | None = None) -> LibraryRow:
    """A library row; each object seen ``n`` times (default: frame_seq + 1), E[v] 0.1 * n."""
    k = seq + 1 if n is None else n
    return LibraryRow(
        t=t,
        frame_seq=seq,
        wall_time=wall,
        source="mapper",
        ids=ids,
        objects={i: (k, 0.1 * k) for i in ids},
    )


def test_a_restarted_mapper_reports_what_it_lost_per_object() -> None:
    libs = [
        lib(1.0, 5, 100.5, (0, 1)),
        lib(1.2, 6, 100.6, (0, 1, 2)),
        lib(1.4, 7, 100.7, (0, 1, 2, 3)),
        lib(1.2, -1, 102.0, (0, 1, 2), n=7),  # came back to frame 6: frame 7 lost
        lib(1.6, 8, 102.2, (0, 1, 2, 4)),
    ]
    lr = library_restore(injected(MAPPER_KILL, 100.8, 1.4, 102.1), libs)
    assert lr is not None
    assert (lr.before, lr.restored, lr.restored_frame_seq) == ((0, 1, 2, 3), (0, 1, 2), -1)
    assert lr.snapshot == (0, 1, 2) and lr.frames_behind == 1 and lr.spawned_last == (3,)
    assert lr.lost == (3,)  # spawned by the one frame lost
    assert [(o.id, o.observations_lost) for o in lr.objects] == [(0, 1), (1, 1), (2, 1), (3, 8)]
    assert lr.objects[0].consistency_change == pytest.approx(-0.1)
    assert lr.objects[3].consistency_change is None
    assert lr.stamp_gap == pytest.approx(0.2)
    report = fault_report(injected(MAPPER_KILL, 100.8, 1.4, 102.1), truth([0.1] * 10), libs)
    r = report["library"]
    assert r["lost"] == [3] and r["restored_frame_seq"] == -1 and r["frames_behind"] == 1
    assert r["objects"][0] == {
        "id": 0,
        "observations_before": 8,
        "observations_restored": 7,
        "observations_lost": 1,
        "consistency_before": 0.8,
        "consistency_restored": pytest.approx(0.7),
        "consistency_change": pytest.approx(-0.1),
    }
    whole = [*libs[:3], lib(1.4, -1, 102.0, (0, 1, 2, 3), n=8)]  # everything came back
    lr = library_restore(injected(MAPPER_KILL, 100.8, 1.4, 102.1), whole)
    assert lr is not None and lr.lost == () and lr.frames_behind == 0
    assert all(o.observations_lost == 0 and o.consistency_change == 0 for o in lr.objects)


def test_a_mapper_that_forgot_objects_or_came_back_empty_loses_them() -> None:
    libs = [lib(1.2, 6, 100.6, (0, 1, 2)), lib(1.2, -1, 102.0, (0, 2), n=7)]
    lr = library_restore(injected(MAPPER_KILL, 100.8, 1.4, 102.1), libs)
    assert lr is not None and lr.lost == (1,) and lr.frames_behind == 0
    libs = [lib(1.2, 6, 100.6, (0, 1, 2)), lib(0.0, 0, 102.0, ())]  # no snapshot: empty
    lr = library_restore(injected(MAPPER_KILL, 100.8, 1.4, 102.1), libs)
    assert lr is not None and lr.snapshot is None and lr.lost == (0, 1, 2)
    assert lr.frames_behind is None
    lr = library_restore(injected(MAPPER_KILL, 100.8, 1.4, None), libs[:1])
    assert lr is not None and lr.restored is None and lr.lost == (0, 1, 2)


def test_the_schedule_injects_each_fault_once_in_order_of_at() -> None:
    late = FaultSpec(at=6.0, service="cbf", action="delay", ms=500, seconds=3.0)
    early = FaultSpec(at=3.0, service="perception", action="freeze", seconds=2.0)
    sched = FaultSchedule([late, early])
    assert sched.due(2.9) == []
    due = sched.due(3.0)
    assert [e.spec for e in due] == [early]
    due[0].injected_wall = 50.0
    assert sched.due(10.0)[0].spec == late and len(sched.due(10.0)) == 1
    assert sched.awaiting_recovery() == [due[0]] and due[0].recovery_due() == 52.0
    failed = sched.due(10.0)[0]
    failed.error = "HTTP 409: cbf is not running"
    assert sched.due(10.0) == [] and not failed.injected
    assert sched.awaiting_recovery() == [due[0]]


@pytest.mark.parametrize(
    ("fields", "why"),
    [
        ({"action": "kill", "seconds": 2.0}, "kill takes neither"),
        ({"action": "freeze"}, "freeze needs seconds"),
        ({"action": "delay", "seconds": 3.0}, "delay needs ms"),
        ({"action": "delay", "ms": 0, "seconds": 3.0}, "ms"),
        ({"action": "freeze", "seconds": -1.0}, "seconds"),
        ({"action": "stall"}, "action"),
        ({"action": "kill", "service": "router"}, "service"),
        ({"action": "kill", "at": -1.0}, "at"),
    ],
)
def test_fault_specs_are_validated(fields: dict[str, object], why: str) -> None:
    data = {"at": 3.0, "service": "mapper", **fields}
    with pytest.raises(ValidationError, match=why):
        FaultSpec.model_validate(data)


def test_labels() -> None:
    assert KILL.label == "kill perception at 2 s"
    spec = FaultSpec(at=4.0, service="cbf", action="delay", ms=500, seconds=3.0)
    assert spec.label == "delay cbf 500 ms for 3 s at 4 s"
    assert FaultSpec(at=4.5, service="cbf", action="freeze", seconds=3.0).label == (
        "freeze cbf for 3 s at 4.5 s"
    )


def test_runs_with_faults_keep_the_default_snapshot_settings(tmp_path: Path) -> None:
    """The fault matrix proves the defaults (issue 17): no faster snapshots when a run has
    faults; the mapper is told the scenario it maps, and resumes only when asked."""
    sc = load_scenario("corridor")

    def mapper_set(settings: RunSettings) -> dict[str, object]:
        text = stack_toml(
            settings,
            sc,
            tmp_path,
            7447,
            8000,
            {"simulator", "perception", "mapper", "cbf", "controller"},
        )
        svc = next(s for s in tomllib.loads(text)["services"] if s["name"] == "mapper")
        return dict(svc["set"])

    plain = mapper_set(RunSettings(scenario="corridor", out=tmp_path))
    faulty = mapper_set(RunSettings(scenario="corridor", out=tmp_path, faults=[MAPPER_KILL]))
    assert plain == faulty and "snapshot_every" not in faulty and "resume_from" not in faulty
    assert plain["scenario"] == map_identity(sc) and str(plain["scenario"]).startswith(
        "corridor@sha256:"
    )
    mine = RunSettings(
        scenario="corridor",
        out=tmp_path,
        faults=[MAPPER_KILL],
        set={"mapper": {"snapshot_every": 2}},
    )
    assert mapper_set(mine)["snapshot_every"] == 2
    resumed = RunSettings(scenario="corridor", out=tmp_path, resume_map=tmp_path / "m.msgpack")
    assert mapper_set(resumed)["resume_from"] == str((tmp_path / "m.msgpack").resolve())
