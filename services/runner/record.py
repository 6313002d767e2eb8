"""What a run records, and the numbers of run.json computed from it (pure).

Rows are plain tuples of floats and strings in simulation time; the recorder fills them
from the bus, these functions only read them.
"""

from __future__ import annotations

import csv
import math
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from services.foundation.boxes import box_signed_distance
from services.foundation.registry import PIPELINE


@dataclass
class TruthRow:
    """Ground truth at one frame."""

    t: float
    frame_seq: int
    x: float
    y: float
    theta: float
    collisions: int
    clearance: float
    wall_time: float
    boxes: dict[str, tuple[float, float, float, float, float]]
    """object name -> footprint [cx, cy, heading, sx, sy]"""


@dataclass
class CommandRow:
    """One velocity command as the run recorded it (vx, vy in m/s, omega in rad/s)."""

    t: float
    frame_seq: int
    vx: float
    vy: float
    omega: float
    status: str
    solve_ms: float
    h: float | None
    wall_time: float


@dataclass
class PoseRow:
    """One pose estimate as the run recorded it (x, y in m, theta in rad)."""

    t: float
    frame_seq: int
    x: float
    y: float
    theta: float
    wall_time: float = math.nan


@dataclass
class ObjectRow:
    """One object of one library as the run recorded it (position in m)."""

    t: float
    id: int
    class_name: str
    stationarity: int
    consistency: float
    x: float
    y: float


@dataclass
class LibraryRow:
    """One ObjectLibrary as received (frame_seq -1: a mapper's restored snapshot)."""

    t: float
    frame_seq: int
    wall_time: float
    source: str
    ids: tuple[int, ...]
    objects: dict[int, tuple[int, float]] = field(default_factory=dict)
    """id -> (observations, E[v]) of each object"""


@dataclass
class RunRecord:
    """Everything recorded during one run."""

    robot_radius: float
    goal: tuple[float, float]
    truth: list[TruthRow] = field(default_factory=list)
    commands: list[CommandRow] = field(default_factory=list)
    poses: list[PoseRow] = field(default_factory=list)
    objects: list[ObjectRow] = field(default_factory=list)
    libraries: list[LibraryRow] = field(default_factory=list)
    grid_walls: dict[int, float] = field(default_factory=dict)
    """frame_seq -> wall time the CbfGrid of that frame was published"""
    path_walls: dict[int, float] = field(default_factory=dict)
    """frame_seq -> wall time the Path of that frame was published (empty: no planner)"""
    paths: list[dict[str, Any]] = field(default_factory=list)
    """Every planned path (a new ``planned_stamp``, status or reason): t, status, reason,
    length, cost,
    library_seq and the waypoints as a list of [x, y]."""
    path_status: dict[str, int] = field(default_factory=dict)
    """Published paths per status."""
    events: list[dict[str, Any]] = field(default_factory=list)
    end_reason: str = "unknown"
    end_time: float | None = None
    stuck_for: float | None = None
    """Simulated s of driving without progress when the run ended 'stuck'."""
    goal_tolerance: float | None = None
    """The goal's position tolerance, m (for run.json's reached definition)."""
    start_wall: float = 0.0
    end_wall: float = 0.0


def _pct(xs: list[float], q: float) -> float | None:
    return float(np.percentile(xs, q)) if xs else None


def min_clearances(rec: RunRecord) -> dict[str, float]:
    """Minimum ground-truth clearance of the robot disk to each object, m."""
    best: dict[str, float] = {}
    for row in rec.truth:
        for name, box in row.boxes.items():
            d = float(box_signed_distance(row.x, row.y, np.array([box]))[0]) - rec.robot_radius
            if d < best.get(name, math.inf):
                best[name] = d
    return best


def path_length(rec: RunRecord) -> float:
    """Length (m) of the true path: the sum of its steps."""
    if len(rec.truth) < 2:
        return 0.0
    xy = np.array([[r.x, r.y] for r in rec.truth])
    return float(np.linalg.norm(np.diff(xy, axis=0), axis=1).sum())


def latencies_ms(rec: RunRecord) -> list[float]:
    """Frame to command latency: truth (published with frame n) to the command for n."""
    sent = {r.frame_seq: r.wall_time for r in rec.truth}
    return [
        1e3 * (c.wall_time - sent[c.frame_seq])
        for c in rec.commands
        if c.frame_seq in sent and c.wall_time >= sent[c.frame_seq]
    ]


STAGES = PIPELINE


def stage_ms(rec: RunRecord) -> dict[str, dict[str, float | None]]:
    """Where one loop step's wall time goes, median and p99 per stage, ms.

    Each stage runs from the publication of its input to the publication of its output
    (so it includes the hop, the decode and the encode): simulator = command n-1 to frame
    n, perception = frame n to pose n, mapper = pose n to library n, cbf = library n to
    grid n, planner = grid n to path n, controller = path n (grid n without a planner) to
    command n. Only frames with every stamp count.
    """
    truth = {r.frame_seq: r.wall_time for r in rec.truth}
    pose = {p.frame_seq: p.wall_time for p in rec.poses if not math.isnan(p.wall_time)}
    lib = {r.frame_seq: r.wall_time for r in rec.libraries if r.frame_seq >= 0}
    grid = rec.grid_walls
    cmd = {c.frame_seq: c.wall_time for c in rec.commands if c.frame_seq >= 0}
    path = rec.path_walls
    stages = STAGES if path else tuple(s for s in STAGES if s != "planner")
    spans: dict[str, list[float]] = {s: [] for s in stages}
    for n in sorted(truth):
        chain = [cmd.get(n - 1), truth[n], pose.get(n), lib.get(n), grid.get(n)]
        chain += [path.get(n), cmd.get(n)] if path else [cmd.get(n)]
        if any(v is None for v in chain):
            continue
        walls = [float(v) for v in chain if v is not None]
        for name, a, b in zip(stages, walls, walls[1:], strict=False):
            spans[name].append(1e3 * (b - a))
    return {s: {"median": _pct(v, 50), "p99": _pct(v, 99)} for s, v in spans.items()}


def summary(rec: RunRecord, settings: dict[str, Any]) -> dict[str, Any]:
    """The numbers of run.json."""
    solve = [c.solve_ms for c in rec.commands if c.status in ("ok", "slack", "fallback")]
    lat = latencies_ms(rec)
    wall = max(rec.end_wall - rec.start_wall, 1e-9)
    pose_err = pose_errors(rec)
    goal_dist = None
    if rec.truth:
        last = rec.truth[-1]
        goal_dist = math.hypot(last.x - rec.goal[0], last.y - rec.goal[1])
    return {
        "settings": settings,
        "end_reason": rec.end_reason,
        "reached_goal": rec.end_reason == "goal_reached",
        "time_to_goal": rec.end_time if rec.end_reason == "goal_reached" else None,
        "stuck_for": rec.stuck_for,
        "goal_tolerance": rec.goal_tolerance,
        "sim_time": rec.truth[-1].t if rec.truth else 0.0,
        "final_distance_to_goal": goal_dist,
        "collisions": rec.truth[-1].collisions if rec.truth else 0,
        "min_clearance": min_clearances(rec),
        "path_length": path_length(rec),
        # the commands that answer a frame: before the first frame (the clock paused until
        # the stack is up) the controller only waits, for as long as the start-up takes
        "qp_status": dict(Counter(c.status for c in rec.commands if c.frame_seq >= 0)),
        "commands_before_first_frame": sum(1 for c in rec.commands if c.frame_seq < 0),
        "solve_ms": {"median": _pct(solve, 50), "p99": _pct(solve, 99)},
        "loop_rate_hz": loop_rate_hz(rec),
        "latency_ms": {"median": _pct(lat, 50), "p99": _pct(lat, 99)},
        # in realtime the controller answers a pose with whichever grid is newest, so the
        # chain frame n -> grid n -> command n only holds in lockstep
        "stage_ms": stage_ms(rec) if settings.get("clock", "lockstep") == "lockstep" else None,
        "localisation_rmse": pose_err,
        "planner": {
            "paths": rec.path_status,
            "plans": len(rec.paths),
            "replans": dict(Counter(p["reason"] for p in rec.paths)),
        }
        if rec.path_walls
        else None,
        "frames": len(rec.truth),
        "commands": len(rec.commands),
        "wall_time": wall,
    }


def loop_rate_hz(rec: RunRecord) -> float:
    """Achieved loop rate: commands per second of wall time.

    Achieved loop rate: commands per second of wall time between the first and the
    last command that answered a frame (start-up and shutdown are not the loop's).
    """
    walls = sorted(c.wall_time for c in rec.commands if c.frame_seq >= 0)
    if len(walls) < 2 or walls[-1] <= walls[0]:
        return 0.0
    return (len(walls) - 1) / (walls[-1] - walls[0])


def pose_errors(rec: RunRecord) -> float | None:
    """RMSE of the estimated position against ground truth at the same frame, m."""
    truth = {r.frame_seq: r for r in rec.truth}
    errs = [
        math.hypot(p.x - truth[p.frame_seq].x, p.y - truth[p.frame_seq].y)
        for p in rec.poses
        if p.frame_seq in truth
    ]
    return float(np.sqrt(np.mean(np.square(errs)))) if errs else None


def write_csvs(rec: RunRecord, out: Path) -> None:
    """trajectory.csv (one row per frame) and objects.csv (one row per object per library)."""
    poses = {p.frame_seq: p for p in rec.poses}
    cmds = {c.frame_seq: c for c in rec.commands}
    with (out / "trajectory.csv").open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(
            [
                "time",
                "frame_seq",
                "x",
                "y",
                "theta",
                "est_x",
                "est_y",
                "est_theta",
                "vx",
                "vy",
                "omega",
                "h",
                "status",
                "clearance",
                "collisions",
            ]
        )
        for r in rec.truth:
            p, c = poses.get(r.frame_seq), cmds.get(r.frame_seq)
            w.writerow(
                [
                    f"{r.t:.3f}",
                    r.frame_seq,
                    f"{r.x:.4f}",
                    f"{r.y:.4f}",
                    f"{r.theta:.4f}",
                    *(
                        ["", "", ""]
                        if p is None
                        else [f"{p.x:.4f}", f"{p.y:.4f}", f"{p.theta:.4f}"]
                    ),
                    *(
                        ["", "", "", "", ""]
                        if c is None
                        else [
                            f"{c.vx:.4f}",
                            f"{c.vy:.4f}",
                            f"{c.omega:.4f}",
                            "" if c.h is None else f"{c.h:.4f}",
                            c.status,
                        ]
                    ),
                    f"{r.clearance:.4f}",
                    r.collisions,
                ]
            )
    with (out / "objects.csv").open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["time", "id", "class", "stationarity", "consistency", "x", "y"])
        for o in rec.objects:
            w.writerow(
                [
                    f"{o.t:.3f}",
                    o.id,
                    o.class_name,
                    o.stationarity,
                    f"{o.consistency:.4f}",
                    f"{o.x:.4f}",
                    f"{o.y:.4f}",
                ]
            )
