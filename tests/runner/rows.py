"""Rows of a run's record, as the tests write them: a robot at rest in free space unless a
test says otherwise, so that each test names only what it is about."""

from __future__ import annotations

from typing import Any

from services.runner.record import CommandRow, LibraryRow, PoseRow, RunRecord, TruthRow


def truth_row(t: float, frame_seq: int, wall_time: float, **fields: Any) -> TruthRow:
    """Ground truth of frame ``frame_seq`` at sim time ``t`` (s), published at
    ``wall_time`` (Unix s): the robot at the world origin heading 0, no collision, 1 m
    clearance and no boxes, unless ``fields`` say otherwise."""
    values: dict[str, Any] = dict(x=0.0, y=0.0, theta=0.0, collisions=0, clearance=1.0, boxes={})
    return TruthRow(t=t, frame_seq=frame_seq, wall_time=wall_time, **(values | fields))


def command_row(t: float, frame_seq: int, wall_time: float, **fields: Any) -> CommandRow:
    """The command answering frame ``frame_seq`` (sim time ``t``, s), published at
    ``wall_time`` (Unix s): zero velocity, status "ok", 1 ms solve, no map (``h`` None),
    unless ``fields`` say otherwise."""
    values: dict[str, Any] = dict(vx=0.0, vy=0.0, omega=0.0, status="ok", solve_ms=1.0, h=None)
    return CommandRow(t=t, frame_seq=frame_seq, wall_time=wall_time, **(values | fields))


def hop_record(
    frames: int, command_after: float, path_after: float | None = None, no_library: int = -1
) -> RunRecord:
    """A record of ``frames`` frames 0.2 s of sim time apart, frame k published at wall
    time 10 + 0.05 k s, each hop of the loop after it at a known delay (s): pose 0.008,
    library 0.020, grid 0.024, path ``path_after`` (no path when None), command
    ``command_after``. Frame ``no_library`` gets no library."""
    rec = RunRecord(robot_radius=0.25, goal=(0.0, 0.0))
    for k in range(frames):
        t, t0 = 0.2 * k, 10.0 + 0.05 * k
        rec.truth.append(truth_row(t, k, t0))
        rec.poses.append(PoseRow(t=t, frame_seq=k, x=0, y=0, theta=0, wall_time=t0 + 0.008))
        if k != no_library:
            rec.libraries.append(
                LibraryRow(t=t, frame_seq=k, wall_time=t0 + 0.020, source="mapper", ids=())
            )
        rec.grid_walls[k] = t0 + 0.024
        if path_after is not None:
            rec.path_walls[k] = t0 + path_after
        rec.commands.append(command_row(t, k, t0 + command_after))
    return rec
