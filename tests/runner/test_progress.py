"""How a run ends: the reached definition, the progress rule, the verdict and exit codes."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import pytest

from schemas.keys import CMD_VEL, OBJECTS, SIM_EVENTS, SIM_TRUTH
from schemas.library import key_library
from schemas.messages import GroundTruth, ObjectLibrary, Pose, SimEvent
from services.bus import FakeBus, FakeHub
from services.cli import main
from services.foundation.scenario import GoalSpec
from services.runner.capture import RunCapture
from services.runner.commands import (
    EXIT_COLLISION,
    EXIT_FINDING_FAILED,
    EXIT_INVALID,
    EXIT_OK,
    EXIT_STUCK,
    EXIT_TIMEOUT,
    run_exit_code,
)
from services.runner.findings import Finding, findings_2, findings_4
from services.runner.progress import ProgressSettings, ProgressTracker, RunJudge, within_goal
from services.runner.record import LibraryRow, ObjectRow, RunRecord
from tests.runner.rows import command_row, truth_row
from tests.schemas.samples import velocity_command

GOAL = GoalSpec(position=(5.0, 0.0), tolerance=0.2)
RULE = ProgressSettings(stuck_after=10.0, min_progress=0.05)
DT = 0.2


def test_reached_is_the_true_pose_inside_the_tolerance_and_the_heading() -> None:
    assert within_goal(4.81, 0.0, 3.0, GOAL)  # 0.19 m, any heading
    assert not within_goal(4.794, 0.0, 0.0, GOAL)  # 0.206 m: the office scene
    headed = GoalSpec(position=(5.0, 0.0), tolerance=0.2, heading=math.pi, heading_tolerance=0.2)
    assert within_goal(5.0, 0.0, -math.pi + 0.1, headed)  # across the wrap
    assert not within_goal(5.0, 0.0, math.pi - 0.3, headed)


def test_a_robot_standing_still_while_driving_is_stuck_after_stuck_after() -> None:
    tracker = ProgressTracker(RULE, GOAL)
    t, x, stuck_at = 0.0, 0.0, None
    for k in range(200):  # 0.1 m per step for 20 steps, then still at x = 2 m
        x = min(2.0, 0.1 * k)
        if tracker.update(t, x, 0.0, "ok"):
            stuck_at = t
            break
        t += DT
    # the last progress was at t = 4.0 s (x reaches 2.0 at k = 20); 10 s after it
    assert stuck_at == pytest.approx(4.0 + 10.0, abs=1e-6)
    assert tracker.stalled == pytest.approx(10.0, abs=1e-6)


def test_holds_for_missing_input_are_waiting_not_stuck() -> None:
    tracker = ProgressTracker(RULE, GOAL)
    tracker.update(0.0, 0.0, 0.0, None)
    t = 0.0
    for status in ["stale_map"] * 100 + ["stale_input"] * 100 + ["no_map", "no_goal"] * 20:
        t += DT
        assert not tracker.update(t, 0.0, 0.0, status)
    assert tracker.stalled == 0.0
    for _ in range(49):  # 9.8 s of driving without progress: not yet
        t += DT
        assert not tracker.update(t, 0.0, 0.0, "goal_reached")
    t += DT
    assert tracker.update(t, 0.0, 0.0, "slack")  # the 50th step: 10 s


def test_a_restarted_simulator_starts_the_rule_afresh() -> None:
    tracker = ProgressTracker(RULE, GOAL)
    for k in range(49):
        assert not tracker.update(DT * k, 1.0, 0.0, "ok")
    assert tracker.stalled > 9.0
    assert not tracker.update(0.0, 0.0, 0.0, "ok")  # time went back to 0
    assert tracker.stalled == 0.0


def test_no_run_ends_timeout_while_the_robot_stands_inside_the_goal() -> None:
    judge = RunJudge(GOAL, RULE)
    t = 0.0
    for k in range(30):  # drives in, then stands at 0.15 m from the goal
        judge.feed(t, k, min(4.85, 0.2 * k), 0.0, 0.0, "ok")
        t += DT
    for k in range(30, 60):
        assert not judge.feed(t, k, 4.85, 0.0, 0.0, "goal_reached")
        t += DT
    for reason in ("timeout", "wall_timeout", "stuck"):
        v = judge.final(reason, t)
        assert (v.end_reason, v.stuck_for) == ("goal_reached", None)
        assert v.end_time == pytest.approx(DT * 24)  # x = 4.8: on the rim at k = 24
    assert judge.final("collision", t).end_reason == "collision"
    assert judge.final("goal_reached", 5.2).end_time == 5.2


def test_a_robot_that_stopped_outside_the_tolerance_is_stuck_with_its_time() -> None:
    judge = RunJudge(GOAL, RULE)
    t, stuck = 0.0, False
    for k in range(200):  # drives to 0.206 m short and stops there ('goal_reached' on its
        x = min(4.794, 0.3 * k)  # estimate)
        stuck = judge.feed(t, k, x, 0.0, 0.0, "ok" if x < 4.794 else "goal_reached")
        if stuck:
            break
        t += DT
    assert stuck and judge.stuck_at is not None
    v = judge.final("stuck", t)
    assert v.end_reason == "stuck" and v.stuck_for == pytest.approx(10.0, abs=1e-9)
    assert judge.final("timeout", t).end_reason == "stuck"  # stuck stays stuck


def test_the_end_cuts_the_libraries_and_objects_with_the_truth() -> None:
    """Libraries of frames after the run's last one (the mapper goes on answering while the
    runner polls, longer on a loaded machine) are cut with the truth, and so are their
    objects: objects.csv ends at the last truth row's time, however long polling went on."""
    rec = RunRecord(robot_radius=0.25, goal=GOAL.position, goal_tolerance=GOAL.tolerance)
    for k in range(8):
        t = DT * k
        rec.truth.append(truth_row(t, k, 100.0 + t, x=0.1 * k))
        rec.commands.append(command_row(t, k, 100.0 + t, vx=0.5, h=1.0))
        rec.libraries.append(LibraryRow(t, k, 100.0 + t, "mapper", (0,), {0: (k + 1, 0.9)}))
        rec.objects.append(ObjectRow(t, 0, "drawer", 1, 0.9, 1.0, 0.0))
    capture = RunCapture(FakeBus("run", FakeHub()), rec)
    capture.end_frame = 4  # scenario_end at frame 4: the run keeps frame 5, its step's truth
    capture.finish(timeout=0.5)
    assert [r.frame_seq for r in rec.truth] == [0, 1, 2, 3, 4, 5]
    assert [r.frame_seq for r in rec.libraries] == [0, 1, 2, 3, 4, 5]
    assert [r.t for r in rec.objects] == pytest.approx([DT * k for k in range(6)])


def test_the_end_waits_for_the_library_of_the_last_frame() -> None:
    """A command can overtake the library it derives from: the end waits for the last
    frame's library as well, so the record keeps it whatever the order of arrival."""
    hub = FakeHub()
    rec = RunRecord(robot_radius=0.25, goal=GOAL.position, goal_tolerance=GOAL.tolerance)
    for k in range(6):
        t = DT * k
        rec.truth.append(truth_row(t, k, 100.0 + t, x=0.1 * k))
        rec.commands.append(command_row(t, k, 100.0 + t, vx=0.5, h=1.0))
        if k < 5:
            rec.libraries.append(LibraryRow(t, k, 100.0 + t, "mapper", (), {}))
    capture = RunCapture(FakeBus("run", hub), rec)
    FakeBus("mapper", hub).publisher(OBJECTS).put(
        key_library(ObjectLibrary(stamp=DT * 5, frame_seq=5, objects=[]), "test-mapper")
    )
    capture.end_frame = 4
    capture.finish(timeout=2.0)
    assert [r.frame_seq for r in rec.libraries] == [0, 1, 2, 3, 4, 5]


def test_the_recorder_ends_a_run_stuck_at_the_frame_the_rule_says() -> None:
    """The runner's recorder on a fake bus: truth and commands as the simulator and the
    controller send them; the run ends 'stuck' at the frame where 10 s of driving without
    progress are complete, and the streams are cut there."""
    hub = FakeHub()
    sim, ctl, runner = FakeBus("simulator", hub), FakeBus("controller", hub), FakeBus("run", hub)
    rec = RunRecord(robot_radius=0.25, goal=GOAL.position, goal_tolerance=GOAL.tolerance)
    recorder = RunCapture(runner, rec, RunJudge(GOAL, RULE))
    truth = sim.publisher(SIM_TRUTH)
    cmds = ctl.publisher(CMD_VEL)
    events = sim.publisher(SIM_EVENTS)
    end: str | None = None
    k = 0
    while end is None and k < 200:
        x = min(3.0, 0.25 * k)  # at x = 3 from frame 12 on (t = 2.4 s)
        truth.put(
            GroundTruth(
                stamp=DT * k,
                frame_seq=k,
                robot=Pose(x=x, y=0.0, theta=0.0),
                objects=[],
                collisions=0,
                in_collision=False,
                clearance=1.0,
            )
        )
        cmds.put(
            velocity_command(
                status="goal_reached", h=1.0, pose_seq=k, grid_seq=k, stamp=DT * k, frame_seq=k
            )
        )
        end = recorder.poll()
        k += 1
    assert end == "stuck"
    assert rec.end_time == pytest.approx(2.4 + 10.0)
    assert recorder.end_frame == 61
    truth.put(
        GroundTruth(
            stamp=DT * k,
            frame_seq=k,
            robot=Pose(x=3.0, y=0.0, theta=0.0),
            objects=[],
            collisions=0,
            in_collision=False,
            clearance=1.0,
        )
    )
    events.put(SimEvent(kind="object_moved"))
    recorder.finish(timeout=2.0)
    assert rec.truth[-1].frame_seq == 62
    recorder.judge_rest()
    assert recorder.judge is not None
    v = recorder.judge.final("stuck", rec.end_time)
    assert v.end_reason == "stuck" and v.stuck_for == pytest.approx(10.0)


@pytest.mark.parametrize(
    ("result", "code"),
    [
        ({"end_reason": "goal_reached", "collisions": 0}, EXIT_OK),
        ({"end_reason": "goal_reached", "collisions": 1}, EXIT_COLLISION),
        ({"end_reason": "collision", "collisions": 1}, EXIT_COLLISION),
        ({"end_reason": "timeout", "collisions": 0}, EXIT_TIMEOUT),
        ({"end_reason": "stuck", "collisions": 0}, EXIT_STUCK),
        ({"end_reason": "wall_timeout", "collisions": 0}, EXIT_INVALID),
    ],
)
def test_run_exit_codes(result: dict[str, Any], code: int) -> None:
    assert run_exit_code(result) == code
    assert (
        len(
            {
                EXIT_OK,
                EXIT_COLLISION,
                EXIT_TIMEOUT,
                EXIT_STUCK,
                EXIT_INVALID,
                EXIT_FINDING_FAILED,
                1,
                2,
            }
        )
        == 8
    )  # distinct, and apart from error/usage


def test_findings_fail_on_numbers_that_break_the_claims() -> None:
    good = {
        "0.03": {"drawer": 0.56},
        "0.1": {"drawer": 0.51},
        "0.3": {"drawer": 0.49},
        "1.0": {"drawer": 0.49},
    }
    assert all(f.passed for f in findings_2(good))
    bad = dict(good, **{"1.0": {"drawer": 0.60}})
    assert not any(f.passed for f in findings_2(bad))
    f4 = findings_4(
        {"reached": True, "collisions": 0, "ids": [1], "recreated_error": None, "deviation": 0.3}
    )
    assert {f.claim: f.passed for f in f4} == {
        "goal reached without collision": True,
        "the robot turns aside by more than 0.15 m": True,
        "the drawer is re-created (two ids)": False,
        "re-created within 0.1 m of its new pose": False,
    }
    # with the planner on, the re-creation is judged on the local run the experiment adds
    local = {
        "reached": True,
        "collisions": 0,
        "ids": [0, 1],
        "recreated_error": 0.03,
        "deviation": 0.4,
    }
    f4 = findings_4(
        {
            "reached": True,
            "collisions": 0,
            "ids": [0],
            "recreated_error": None,
            "deviation": 1.2,
            "local": local,
        }
    )
    assert all(f.passed for f in f4) and len(f4) == 5
    assert sum("(planner off)" in f.claim for f in f4) == 3
    f4 = findings_4(
        {
            "reached": True,
            "collisions": 0,
            "ids": [0],
            "deviation": 1.2,
            "local": dict(local, ids=[0], recreated_error=None),
        }
    )
    assert [f.passed for f in f4] == [True, True, True, False, False]


def test_experiments_exit_with_finding_failed(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    def fake_run_all(run: Any, out: Path, base: Any, only: Any) -> tuple[Path, list[Finding]]:
        return out / "report.md", [Finding(2, "claim", False, "0.60 m")]

    monkeypatch.setattr("services.runner.experiments.run_all", fake_run_all)
    assert main(["experiments", "--out", str(tmp_path)]) == EXIT_FINDING_FAILED

    def passing(run: Any, out: Path, base: Any, only: Any) -> tuple[Path, list[Finding]]:
        return out / "report.md", [Finding(2, "claim", True, "0.56 m")]

    monkeypatch.setattr("services.runner.experiments.run_all", passing)
    assert main(["experiments", "--out", str(tmp_path)]) == EXIT_OK


def _capture_grids(library_first: bool) -> list[tuple[float, int, dict[int, float] | None]]:
    """Kept grids (t, frame, consistencies) of a capture that gets frames 0-5, each
    frame's library and grid, the library before or after the grid of its frame."""
    from schemas.keys import CBF_GRID
    from tests.schemas.samples import grid, library

    hub = FakeHub()
    rec = RunRecord(robot_radius=0.25, goal=GOAL.position, goal_tolerance=GOAL.tolerance)
    capture = RunCapture(FakeBus("run", hub), rec)
    objects = FakeBus("mapper", hub).publisher(OBJECTS)
    grids = FakeBus("cbf", hub).publisher(CBF_GRID)
    lib = library()
    for k in range(6):
        consistency = 0.5 + 0.08 * k  # every frame's library moves E[v] on
        obj = lib.objects[0].model_copy(update={"consistency": consistency})
        msg = ObjectLibrary(stamp=DT * k, frame_seq=k, objects=[obj])
        g = grid().model_copy(update={"stamp": DT * k, "frame_seq": k})
        if library_first:
            objects.put(key_library(msg, "test-mapper"))
            capture.poll()
            grids.put(g)
        else:
            grids.put(g)
            capture.poll()  # the grid of frame k is in before its library
            objects.put(key_library(msg, "test-mapper"))
        capture.poll()
    return [(s.t, s.frame_seq, s.consistency) for s in capture.grids]


def test_kept_grids_carry_their_own_frames_library_whatever_the_order_of_arrival() -> None:
    in_order = _capture_grids(library_first=True)
    assert [f for _, f, _ in in_order] == [0, 1, 2, 3, 4, 5]
    assert [c[3] for _, _, c in in_order if c] == pytest.approx([0.5 + 0.08 * k for k in range(6)])
    assert _capture_grids(library_first=False) == in_order
