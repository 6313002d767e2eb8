"""One closed-loop run: start the stack, send the goal, record, stop, write the results.

The stack runs under the supervisor in its own process (on free loopback ports, so a
run never collides with a stack started by ``make run``); this process records what it
needs from the bus and writes ``run.json``, ``trajectory.csv``, ``objects.csv`` and the
figures into the output directory. The goal is re-sent every ``GOAL_RESEND`` s so that a
restarted controller gets it back.
"""

from __future__ import annotations

import importlib.util
import json
import logging
import math
import signal
import socket
import subprocess
import sys
import time
from typing import Any

import httpx
import numpy as np

from schemas.messages import (
    CbfGrid,
    GroundTruth,
    ObjectLibrary,
    PoseEstimate,
    SimControl,
    SimEvent,
    VelocityCommand,
)
from schemas.messages import Goal as GoalMsg
from services.bus import Bus, BusConfig, open_bus
from services.runner.config import RunSettings
from services.runner.figures import GridSnapshot, consistency_plot, regions_over_time, top_down
from services.runner.record import (
    CommandRow,
    ObjectRow,
    PoseRow,
    RunRecord,
    TruthRow,
    summary,
    write_csvs,
)
from services.runner.stack import stack_toml
from services.simulator.scenario import Scenario, load_scenario

log = logging.getLogger("semnav.run")
GOAL_RESEND = 2.0  # s of wall time
SNAPSHOT_EVERY = 1.0  # s of simulation time between kept CBF grids


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def available_services() -> set[str]:
    """Services whose package is installed (``python -m services.<name>`` works)."""
    names = ("simulator", "perception", "mapper", "cbf", "controller", "dashboard")
    return {n for n in names if importlib.util.find_spec(f"services.{n}.__main__") is not None}


def _changed(before: dict[int, float] | None, after: dict[int, float] | None) -> bool:
    """Did an object appear, vanish or change its E[v] by more than 0.03?"""
    if before is None or after is None:
        return before is not after
    if before.keys() != after.keys():
        return True
    return any(abs(after[i] - before[i]) > 0.03 for i in after)


class Recorder:
    """Subscribes to what a run needs and turns messages into record rows."""

    def __init__(self, bus: Bus, rec: RunRecord) -> None:
        self.bus = bus
        self.rec = rec
        self.truth = bus.queue("sim/truth", GroundTruth, maxlen=100_000)
        self.cmds = bus.queue("controller/cmd_vel", VelocityCommand, maxlen=100_000)
        self.poses = bus.queue("perception/pose", PoseEstimate, maxlen=100_000)
        self.events = bus.queue("sim/events", SimEvent, maxlen=10_000)
        self.library = bus.latest("mapper/objects", ObjectLibrary)
        self.grid = bus.latest("cbf/grid", CbfGrid)
        self.grids: list[GridSnapshot] = []
        self.last_grid: GridSnapshot | None = None
        self.last_status = "-"

    def poll(self) -> str | None:
        """Move new messages into the record; returns why the run ended, if it did."""
        rec = self.rec
        end: str | None = None
        for t in self.truth.drain():
            rec.truth.append(TruthRow(
                t=t.stamp, frame_seq=t.frame_seq, x=t.robot.x, y=t.robot.y, theta=t.robot.theta,
                collisions=t.collisions, clearance=t.clearance, wall_time=t.wall_time,
                boxes={o.name: (o.position[0], o.position[1], o.heading, o.size[0], o.size[1])
                       for o in t.objects}))
        for c in self.cmds.drain():
            rec.commands.append(CommandRow(t=c.stamp, frame_seq=c.frame_seq, vx=c.vx, vy=c.vy,
                                           omega=c.omega, status=c.status, solve_ms=c.solve_ms,
                                           h=c.h, wall_time=c.wall_time))
            self.last_status = c.status
        for p in self.poses.drain():
            rec.poses.append(PoseRow(t=p.stamp, frame_seq=p.frame_seq, x=p.x, y=p.y,
                                     theta=p.theta))
        lib = self.library.take()
        if lib is not None:
            for o in lib.objects:
                rec.objects.append(ObjectRow(t=lib.stamp, id=o.id, class_name=o.class_name,
                                             stationarity=o.stationarity,
                                             consistency=o.consistency,
                                             x=o.position[0], y=o.position[1]))
        g = self.grid.take()
        if g is not None:
            lib_now = self.library.peek()
            snap = GridSnapshot(t=g.stamp, origin=(g.origin[0], g.origin[1]),
                                resolution=g.resolution, h=g.h.copy(), cutoff=g.params.cutoff,
                                mode=g.mode, object_id=g.object_id.copy(),
                                consistency=None if lib_now is None else
                                {o.id: o.consistency for o in lib_now.objects})
            self.last_grid = snap
            if not self.grids or snap.t >= self.grids[-1].t + SNAPSHOT_EVERY or _changed(
                self.grids[-1].consistency, snap.consistency
            ):
                self.grids.append(snap)
        for e in self.events.drain():
            rec.events.append({"t": e.stamp, "kind": e.kind, "object": e.object_name,
                               "reason": e.reason})
            if e.kind == "scenario_end":
                end = e.reason or "ended"
                rec.end_time = e.stamp
        return end


class Run:
    """Orchestrates one run; ``execute()`` returns the run.json summary."""

    def __init__(self, settings: RunSettings, progress: bool = True) -> None:
        self.settings = settings
        self.scenario: Scenario = load_scenario(settings.scenario)
        self.out = settings.out
        self.progress = progress
        self.router_port = free_port()
        self.api_port = free_port()
        self.proc: subprocess.Popen[bytes] | None = None
        self.record: RunRecord | None = None
        self.grids: list[GridSnapshot] = []

    def _start_stack(self) -> None:
        self.out.mkdir(parents=True, exist_ok=True)
        text = stack_toml(self.settings, self.scenario, self.out, self.router_port,
                          self.api_port, available_services())
        stack_file = self.out / "stack.toml"
        stack_file.write_text(text)
        with (self.out / "stack.log").open("wb") as logf:  # the child keeps its own copy
            self.proc = subprocess.Popen(
                [sys.executable, "-m", "services.supervisor", "--stack", str(stack_file)],
                stdout=logf, stderr=subprocess.STDOUT, start_new_session=True)

    def _wait_ready(self) -> None:
        deadline = time.monotonic() + self.settings.ready_timeout
        url = f"http://127.0.0.1:{self.api_port}/health"
        while time.monotonic() < deadline:
            if self.proc is not None and self.proc.poll() is not None:
                raise RuntimeError(f"the stack exited ({self.proc.returncode}); see "
                                   f"{self.out / 'stack.log'}")
            try:
                if httpx.get(url, timeout=1.0).json().get("ready"):
                    return
            except httpx.HTTPError:
                pass
            time.sleep(0.1)
        raise RuntimeError(f"the stack was not ready after {self.settings.ready_timeout} s")

    def _stop_stack(self) -> None:
        if self.proc is None or self.proc.poll() is not None:
            return
        self.proc.send_signal(signal.SIGTERM)
        try:
            self.proc.wait(timeout=60)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()

    def execute(self) -> dict[str, Any]:
        sc = self.scenario
        goal = GoalMsg(x=sc.goal.position[0], y=sc.goal.position[1], theta=sc.goal.heading,
                       tolerance=sc.goal.tolerance)
        rec = RunRecord(robot_radius=sc.robot.radius, goal=(goal.x, goal.y))
        self.record = rec
        self._start_stack()
        bus: Bus | None = None
        try:
            self._wait_ready()
            bus = open_bus("runner", BusConfig(connect=[f"tcp/127.0.0.1:{self.router_port}"]))
            recorder = Recorder(bus, rec)
            goal_pub = bus.publisher("goal", GoalMsg)
            control = bus.publisher("sim/control", SimControl)
            bus.start()
            self._drive(bus, recorder, goal_pub, control, goal, rec)
        finally:
            if bus is not None:
                bus.close()
            self._stop_stack()
        self.grids = recorder.grids
        return self._write(rec, recorder.grids, recorder.last_grid)

    def _drive(self, bus: Bus, recorder: Recorder, goal_pub: Any, control: Any,
               goal: GoalMsg, rec: RunRecord) -> None:
        s = self.settings
        # routes propagate asynchronously: the goal goes out a few times before the clock
        for _ in range(3):
            goal_pub.put(goal)
            bus.wait(0.1)
        rec.start_wall = time.time()
        started = time.monotonic()
        last_goal = last_print = last_resume = 0.0
        while True:
            now = time.monotonic()
            if not rec.truth and now - last_resume > 1.0:
                control.put(SimControl(action="resume"))
                last_resume = now
            if now - last_goal > GOAL_RESEND:
                goal_pub.put(goal)
                last_goal = now
            end = recorder.poll()
            if end is None and s.stop_on_collision and rec.truth and rec.truth[-1].collisions:
                end, rec.end_time = "collision", rec.truth[-1].t
            if end is None and now - started > s.wall_timeout:
                end = "wall_timeout"
            if self.progress and now - last_print > 1.0:
                self._print_progress(recorder, rec)
                last_print = now
            if end is not None:
                rec.end_reason = end
                break
            bus.wait(0.1)
        rec.end_wall = time.time()
        if self.progress:
            self._print_progress(recorder, rec)
            print(file=sys.stderr)

    def _print_progress(self, recorder: Recorder, rec: RunRecord) -> None:
        if not rec.truth:
            print("\rwaiting for the first frame...", end="", file=sys.stderr, flush=True)
            return
        t = rec.truth[-1]
        dist = math.hypot(t.x - rec.goal[0], t.y - rec.goal[1])
        print(f"\rt = {t.t:6.1f} s   distance to goal {dist:5.2f} m   clearance "
              f"{t.clearance:5.2f} m   controller {recorder.last_status:12s}   "
              f"collisions {t.collisions}", end="", file=sys.stderr, flush=True)

    def _write(self, rec: RunRecord, grids: list[GridSnapshot],
               last_grid: GridSnapshot | None) -> dict[str, Any]:
        s = self.settings
        settings = {"scenario": self.scenario.name, "map": s.map, "controller": s.controller,
                    "gamma": s.gamma, "clock": s.clock, "seed": s.seed, "max_time": s.max_time,
                    "services": sorted(available_services())}
        result = summary(rec, settings)
        (self.out / "run.json").write_text(json.dumps(result, indent=2))
        write_csvs(rec, self.out)
        title = (f"{self.scenario.name}: {s.map} map, {s.controller} controller, "
                 f"gamma {s.gamma} ({rec.end_reason})")
        if last_grid is not None:
            np.savez_compressed(self.out / "grid_final.npz", h=last_grid.h,
                                object_id=np.asarray(last_grid.object_id),
                                origin=np.array(last_grid.origin),
                                resolution=last_grid.resolution, t=last_grid.t)
        top_down(rec, last_grid, self.out / "top_down.png", title)
        if grids:
            regions_over_time(rec, grids, self.out / "regions.png", title)
        if rec.objects:
            consistency_plot(rec, self.out / "consistency.png", title)
        return result
