"""The frozen-mapper experiment (issue 17, section 2): a map that stops being rebuilt must
stop the robot.

During a lockstep ``corridor`` run the mapper is frozen (SIGSTOP for ``FREEZE_S`` s) and an
outside client publishes, once per frame while it is frozen, a library that decodes but
that the CBF must reject (two objects sharing one id), stamped with that frame.
The CBF sends its last good grid again for it; before CbfGrid/2 that grid carried the new
frame and the controller drove on the old map (0.70 m, status ``ok``). Now the grid says
it is not built from the newest library (``degraded``) and the controller stops
(``stale_map``): from the first frame the mapper missed to the last, the robot stays within
5 cm; once the mapper is back the run reaches the goal.
"""

from __future__ import annotations

import itertools
import math
import threading
from pathlib import Path

import httpx

from schemas.keys import OBJECTS, SIM_TRUTH
from schemas.messages import ObjectLibraryDelta
from services.bus import BusConfig, open_bus
from services.runner.config import FaultSpec, RunSettings
from services.runner.run import Run
from tests.cbf.cbf_fixtures import box_tsdf
from tests.cbf.test_cbf_node import library_message

AT = 4.0  # s of simulation time: the robot is under way
FREEZE_S = 3.0
HOLD = 0.05  # m
DT = 0.2  # the control period, s of simulation time


def duplicate_id_library(stamp: float, frame_seq: int) -> ObjectLibraryDelta:
    """Two valid object TSDFs with the same id: the wire accepts it, the CBF must not."""
    a = box_tsdf((20.0, 20.0), (0.3, 0.3), object_id=5, consistency=1.0, stationarity=1)
    b = box_tsdf((22.0, 20.0), (0.3, 0.3), object_id=5, consistency=1.0, stationarity=1)
    return library_message([a, b], stamp, frame_seq)


class Intruder:
    """An outside client: for each frame while the supervisor reports the mapper frozen, it
    publishes the bad library stamped with that frame (once per frame)."""

    def __init__(self, endpoint: str, api: str) -> None:
        self.endpoint = endpoint
        self.api = api
        self.sent: list[int] = []
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self.run, daemon=True)

    def mapper_frozen(self) -> bool:
        try:
            row = httpx.get(f"{self.api}/services/mapper", timeout=5.0).json()
        except (httpx.HTTPError, ValueError):
            return False  # the stack is not up yet, or going down
        return bool(row.get("state") == "frozen")

    def run(self) -> None:
        bus = open_bus("intruder", BusConfig(connect=[self.endpoint]))
        try:
            truth = bus.queue(SIM_TRUTH, maxlen=10_000)
            pub = bus.publisher(OBJECTS)
            while not self.stop.is_set():
                bus.wait(0.05)
                frames = [t for t in truth.drain() if t.stamp >= AT]
                if frames and self.mapper_frozen():
                    newest = frames[-1]
                    pub.put(duplicate_id_library(newest.stamp, newest.frame_seq))
                    self.sent.append(newest.frame_seq)
        finally:
            bus.close()


def test_a_frozen_mapper_and_rejected_libraries_hold_the_robot(tmp_path: Path) -> None:
    run = Run(
        RunSettings(
            scenario="corridor",
            max_time=60.0,
            out=tmp_path,
            wall_timeout=300.0,
            faults=[FaultSpec(at=AT, service="mapper", action="freeze", seconds=FREEZE_S)],
        ),
        progress=False,
    )
    intruder = Intruder(f"tcp/127.0.0.1:{run.router_port}", f"http://127.0.0.1:{run.api_port}")
    intruder.thread.start()
    try:
        s = run.execute()
    finally:
        intruder.stop.set()
        intruder.thread.join(10.0)
    rec = run.record
    assert rec is not None
    (f,) = s["faults"]
    assert f["injected"] and f["recovered"], f
    sent = sorted(intruder.sent)
    assert len(sent) >= 2, f"bad libraries only for frames {sent}"
    counters = s["services"]["cbf"]["counters"]
    assert counters["libraries_rejected"] >= 2
    assert s["qp_status"].get("stale_map", 0) >= 2, s["qp_status"]

    # The robot holds from the first frame the mapper missed (the command of its last
    # library's frame still acts for one control period) to the first frame the mapper
    # answers in time again. Both ends are read from the mapper's own libraries, not from
    # the wall-timed fault instants: the freeze lands some wall time after the runner asks
    # for it, and the supervisor is polled for the recovery, so under load those are off
    # by a frame or more. The freeze is the longest pause between two of its libraries;
    # after it the mapper works through its backlog (old frames, after their commands
    # went out) before it answers a frame before that frame's command.
    mapper = sorted(
        (lib for lib in rec.libraries if lib.source == "mapper" and lib.frame_seq >= 0),
        key=lambda lib: lib.wall_time,
    )
    pause, last = max(
        ((b.wall_time - a.wall_time, a) for a, b in itertools.pairwise(mapper)),
        key=lambda gap: gap[0],
    )
    # the frame of `at` may already be one the mapper missed
    assert pause >= 0.8 * FREEZE_S and last.t >= AT - DT - 1e-6, (pause, last.t)
    command_wall = {c.frame_seq: c.wall_time for c in rec.commands}
    back = min(
        (
            lib
            for lib in mapper
            if lib.frame_seq > last.frame_seq
            and lib.wall_time < command_wall.get(lib.frame_seq, -math.inf)
        ),
        key=lambda lib: lib.frame_seq,
    )
    t0, t1 = last.t + DT, back.t
    window = [r for r in rec.truth if t0 - 1e-6 <= r.t <= t1 + 1e-6]
    assert len(window) >= 3, [r.t for r in rec.truth]
    x0, y0 = window[0].x, window[0].y
    moved = max(math.hypot(r.x - x0, r.y - y0) for r in window)
    cmds = {c.frame_seq: (c.status, round(c.vx, 3)) for c in rec.commands}
    trace = [(round(r.t, 2), round(r.x, 3), cmds.get(r.frame_seq)) for r in window]
    assert moved <= HOLD, f"the robot drove {moved:.3f} m on a map no longer built: {trace}"
    frames = {r.frame_seq for r in window[:-1]}
    statuses = [c.status for c in rec.commands if c.frame_seq in frames]
    assert statuses and set(statuses) <= {"stale_map", "stale_input"}, set(statuses)
    assert statuses.count("stale_map") >= 2, statuses  # the rejected libraries. grids
    assert max(math.hypot(c.vx, c.vy) for c in rec.commands if c.frame_seq in frames) == 0.0

    # the mapper back, the robot goes on and reaches the goal, without collision
    assert s["reached_goal"], s["end_reason"]
    assert s["collisions"] == 0
    assert rec.truth[-1].t > t1
