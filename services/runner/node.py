"""One closed-loop run: start the stack, send the goal, record, stop, write the results.

The stack runs under the supervisor in its own process (on free loopback ports, so a
run never collides with a stack started by ``make run``); this process records what it
needs from the bus and writes ``run.json``, ``trajectory.csv``, ``objects.csv`` and the
figures into the output directory. The goal goes out once on a latched key (a restarted
controller gets it back from the bus, see ``services.bus``), and the clock's ``resume``
every ``RESUME_AFTER`` s until the first truth comes (the simulator starts paused).

How a run ends (:mod:`services.runner.progress`): the simulator's ``scenario_end``
(``goal_reached`` on the true pose, or ``timeout`` at ``max_time``), a collision, the
progress rule (``stuck``, with ``stuck_for``) or ``wall_timeout``; a run whose robot stands
inside the goal at its last frame is ``goal_reached`` whatever ended it but a collision.

A restarted simulator ends the run (:data:`SIMULATOR_RESTARTED`): the supervisor's view of
it (pid, restarts) is read every ``SERVICES_POLL`` s, and frames whose ``frame_seq`` starts
again are a second sign; the restarted one is never resumed.

Faults (``RunSettings.faults``): each is injected through the supervisor's HTTP API once
the recorded simulation time reaches its ``at``; the wall and simulation time of the
injection and of the recovery go into run.json's ``faults`` (see
:mod:`services.runner.faults`), and the supervisor's view of every service at the end
(restarts, alive, counters) into its ``services``.
"""

from __future__ import annotations

import contextlib
import importlib.util
import json
import logging
import math
import signal
import socket
import subprocess
import sys
import time
from typing import Any, TypeVar

import httpx
import numpy as np

from schemas.classes import load_class_table
from schemas.keys import (
    CBF_GRID,
    CMD_VEL,
    GOAL,
    OBJECTS,
    PATH,
    POSE,
    SIM_CONTROL,
    SIM_EVENTS,
    SIM_TRUTH,
)
from schemas.messages import Goal as GoalMsg
from schemas.messages import (
    ObjectLibrary,
    SimControl,
)
from schemas.snapshot import check_resume, read_header
from services.bus import Bus, BusConfig, open_bus
from services.foundation.registry import SERVICES
from services.foundation.scenario import Scenario, load_scenario
from services.recorder.config import RecorderSettings
from services.recorder.node import Recorder as WireRecorder
from services.recorder.pacing import FRAME_KEY
from services.runner.config import RunSettings
from services.runner.faults import (
    FaultEvent,
    FaultSchedule,
    fault_report,
    first_output_after,
    output_walls,
)
from services.runner.figures import GridSnapshot, consistency_plot, regions_over_time, top_down
from services.runner.progress import RunJudge
from services.runner.record import (
    CommandRow,
    LibraryRow,
    ObjectRow,
    PoseRow,
    RunRecord,
    TruthRow,
    summary,
    write_csvs,
)
from services.runner.stack import map_identity, resolve_settings, service_settings, stack_toml

log = logging.getLogger("semnav.run")
SIMULATOR_RESTARTED = "simulator_restarted"
"""End reason of a run whose simulator restarted: the new one starts its scenario again
from t = 0 (robot at its start, objects at their scripted start) while perception's
localisation, the mapper's library and the controller's goal carry on from the old world,
so the rest of the record would not be one closed-loop run. Such a run is invalid
(run.json ``valid: false``) and ``semnav run`` exits with its invalid-run code."""
INVALID_END_REASONS = frozenset({SIMULATOR_RESTARTED})
RESTART_WAIT = 30.0  # s of wall time a run that ends on a restart waits for the simulator
SERVICES_POLL = 0.5  # s of wall time between looks at the supervisor's view of the simulator
DRAIN_TIMEOUT = 5.0  # s of wall time a recorded run waits for its last frame's chain
DRAIN_QUIET = 0.5  # s of wall time without a new frame before run.mcap is closed
RESUME_AFTER = 1.0  # s of wall time without truth before the clock's resume is re-sent
API_TIMEOUT = 10.0  # s, one HTTP request to the supervisor
SNAPSHOT_EVERY = 1.0  # s of simulation time between kept CBF grids


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def available_services() -> set[str]:
    """Services whose package is installed (``python -m services.<name>`` works)."""
    return {n for n in SERVICES if importlib.util.find_spec(f"services.{n}.__main__") is not None}


R = TypeVar("R", TruthRow, CommandRow, PoseRow)


def _cut_tail(rows: list[R], last: int) -> list[R]:
    """``rows`` without the trailing ones of frames after ``last`` (only the tail: after
    a restarted simulator, earlier rows may carry larger frame numbers).
    """
    i = len(rows)
    while i > 0 and rows[i - 1].frame_seq > last:
        i -= 1
    return rows[:i]


def _changed(before: dict[int, float] | None, after: dict[int, float] | None) -> bool:
    """Did an object appear, vanish or change its E[v] by more than 0.03?"""
    if before is None or after is None:
        return before is not after
    if before.keys() != after.keys():
        return True
    return any(abs(after[i] - before[i]) > 0.03 for i in after)


class Recorder:
    """Subscribes to what a run needs and turns messages into record rows."""

    def __init__(self, bus: Bus, rec: RunRecord, judge: RunJudge | None = None) -> None:
        self.bus = bus
        self.rec = rec
        self.judge = judge
        self._status_of: dict[int, str] = {}  # frame_seq -> status of the command answering it
        self._cmd_frame = -1  # newest frame_seq answered by a command
        self.truth = bus.queue(SIM_TRUTH, maxlen=100_000)
        self.cmds = bus.queue(CMD_VEL, maxlen=100_000)
        self.poses = bus.queue(POSE, maxlen=100_000)
        self.events = bus.queue(SIM_EVENTS, maxlen=10_000)
        self.libraries = bus.queue(OBJECTS, maxlen=10_000)
        self.library: ObjectLibrary | None = None
        self.grid = bus.queue(CBF_GRID, maxlen=10_000)
        self.path = bus.queue(PATH, maxlen=100_000)
        self._planned: tuple[float, str, str] | None = None
        self._consistency: dict[int, dict[int, float]] = {}  # frame_seq -> {id: E[v]}
        self.grids: list[GridSnapshot] = []
        self.last_grid: GridSnapshot | None = None
        self.last_status = "-"
        self.end_frame: int | None = None
        self.restarted: str | None = None
        """Why the simulator is known to have restarted (its frames started again)."""

    def dropped(self) -> int:
        """Messages the recorder's queues dropped (a record that lost data: must be 0)."""
        return sum(
            q.dropped
            for q in (
                self.truth,
                self.cmds,
                self.poses,
                self.events,
                self.libraries,
                self.grid,
                self.path,
            )
        )

    def poll(self) -> str | None:
        """Move new messages into the record; returns why the run ended, if it did."""
        rec = self.rec
        end: str | None = None
        for t in self.truth.drain():
            if self.restarted is not None:
                continue  # a restarted simulator's world is not this run's
            if rec.truth and t.frame_seq <= rec.truth[-1].frame_seq:
                self.restarted = (
                    f"the simulator's frames started again (frame {t.frame_seq} "
                    f"at t = {t.stamp:.1f} s after frame "
                    f"{rec.truth[-1].frame_seq} at t = {rec.truth[-1].t:.1f} s)"
                )
                continue
            rec.truth.append(
                TruthRow(
                    t=t.stamp,
                    frame_seq=t.frame_seq,
                    x=t.robot.x,
                    y=t.robot.y,
                    theta=t.robot.theta,
                    collisions=t.collisions,
                    clearance=t.clearance,
                    wall_time=t.wall_time,
                    boxes={
                        o.name: (o.position[0], o.position[1], o.heading, o.size[0], o.size[1])
                        for o in t.objects
                    },
                )
            )
        for c in self.cmds.drain():
            rec.commands.append(
                CommandRow(
                    t=c.stamp,
                    frame_seq=c.frame_seq,
                    vx=c.vx,
                    vy=c.vy,
                    omega=c.omega,
                    status=c.status,
                    solve_ms=c.solve_ms,
                    h=c.h,
                    wall_time=c.wall_time,
                )
            )
            self.last_status = c.status
            if c.frame_seq >= 0:
                self._status_of.setdefault(c.frame_seq, c.status)
                self._cmd_frame = max(self._cmd_frame, c.frame_seq)
        for p in self.poses.drain():
            rec.poses.append(
                PoseRow(
                    t=p.stamp,
                    frame_seq=p.frame_seq,
                    x=p.x,
                    y=p.y,
                    theta=p.theta,
                    wall_time=p.wall_time,
                )
            )
        for lib in self.libraries.drain():  # every library: a restored one is followed fast
            rec.libraries.append(
                LibraryRow(
                    t=lib.stamp,
                    frame_seq=lib.frame_seq,
                    wall_time=lib.wall_time,
                    source=lib.source,
                    ids=tuple(o.id for o in lib.objects),
                    objects={o.id: (o.n_observations, o.consistency) for o in lib.objects},
                )
            )
            for o in lib.objects:
                rec.objects.append(
                    ObjectRow(
                        t=lib.stamp,
                        id=o.id,
                        class_name=o.class_name,
                        stationarity=o.stationarity,
                        consistency=o.consistency,
                        x=o.position[0],
                        y=o.position[1],
                    )
                )
            self.library = lib
            self._consistency[lib.frame_seq] = {o.id: o.consistency for o in lib.objects}
        # every grid, each with the library of its own frame, so which grids are kept
        # depends only on the run, not on when this loop happened to poll
        for g in self.grid.drain():
            rec.grid_walls.setdefault(g.frame_seq, g.wall_time)
            cons = self._consistency.get(g.frame_seq)
            if cons is None and self.library is not None:
                cons = {o.id: o.consistency for o in self.library.objects}
            snap = GridSnapshot(
                t=g.stamp,
                origin=(g.origin[0], g.origin[1]),
                resolution=g.resolution,
                h=g.h.copy(),
                cutoff=g.params.cutoff,
                mode=g.mode,
                object_id=g.object_id.copy(),
                consistency=cons,
            )
            self.last_grid = snap
            if (
                not self.grids
                or snap.t >= self.grids[-1].t + SNAPSHOT_EVERY
                or _changed(self.grids[-1].consistency, snap.consistency)
            ):
                self.grids.append(snap)
        for seq in [
            k for k in self._consistency if k < (rec.truth[-1].frame_seq - 50 if rec.truth else 0)
        ]:
            del self._consistency[seq]
        for path in self.path.drain():
            rec.path_walls.setdefault(path.frame_seq, path.wall_time)
            rec.path_status[path.status] = rec.path_status.get(path.status, 0) + 1
            key = (path.planned_stamp, path.status, path.reason)
            if key != self._planned:  # a new plan (or a new answer without one)
                self._planned = key
                rec.paths.append(
                    {
                        "t": path.planned_stamp,
                        "status": path.status,
                        "reason": path.reason,
                        "length": path.length,
                        "cost": path.cost,
                        "library_seq": path.library_seq,
                        "waypoints": path.waypoints.tolist(),
                    }
                )
        for e in self.events.drain():
            rec.events.append(
                {"t": e.stamp, "kind": e.kind, "object": e.object_name, "reason": e.reason}
            )
            if e.kind == "scenario_end":
                end = e.reason or "ended"
                rec.end_time = e.stamp
                self.end_frame = e.frame_seq
        if end is None and self._judge_frames(final=False):
            assert self.judge is not None and self.judge.stuck_at is not None
            stuck_t, stuck_frame, _ = self.judge.stuck_at
            end, rec.end_time, self.end_frame = "stuck", stuck_t, stuck_frame - 1
        return end

    def _judge_frames(self, final: bool) -> bool:
        """Feed the judge every truth row whose preceding command has had time to arrive
        (a command answering its frame or a later one was recorded, or five more frames
        came); all of them when ``final``. True once the run is stuck.
        """
        judge, truth = self.judge, self.rec.truth
        if judge is None:
            return False
        stuck = judge.stuck_at is not None
        while judge.fed < len(truth) and not stuck:
            row = truth[judge.fed]
            if not (final or self._cmd_frame >= row.frame_seq or len(truth) > judge.fed + 5):
                break
            stuck = judge.feed(
                row.t,
                row.frame_seq,
                row.x,
                row.y,
                row.theta,
                self._status_of.get(row.frame_seq - 1),
            )
        return stuck

    def finish(self, timeout: float = 5.0) -> None:
        """After a scenario end: wait for the truth of the step that ended it (frame
        ``end_frame + 1``; the simulator steps on after the end) and cut every stream
        there, so that the record of a run does not depend on when polling stopped.
        """
        if self.end_frame is None:
            return
        last = self.end_frame + 1
        deadline = time.monotonic() + timeout

        def have(rows: list[TruthRow] | list[CommandRow]) -> bool:
            return any(r.frame_seq >= last for r in rows[-3:])

        # the truth of that frame, and (if the controller is up) the command answering it
        while not (have(self.rec.truth) and have(self.rec.commands)):
            if time.monotonic() > deadline:
                if not have(self.rec.truth):
                    return
                break
            self.bus.wait(0.05)
            self.poll()
        rec = self.rec
        rec.truth = _cut_tail(rec.truth, last)
        rec.commands = _cut_tail(rec.commands, last)
        rec.poses = _cut_tail(rec.poses, last)

    def judge_rest(self) -> None:
        """After the end: the judge sees every kept truth row (for the final verdict)."""
        if self.judge is not None and self.judge.stuck_at is None:
            self.judge.fed = min(self.judge.fed, len(self.rec.truth))
            self._judge_frames(final=True)


class Run:
    """Orchestrates one run; ``execute()`` returns the run.json summary."""

    def __init__(self, settings: RunSettings, progress: bool = True) -> None:
        """Raises ScenarioError or ClassTableError for a bad scenario or class table."""
        table = None if settings.classes is None else load_class_table(settings.classes)
        self.scenario: Scenario = load_scenario(settings.scenario, table)
        settings = resolve_settings(settings, self.scenario)  # the scenario's defaults
        self.settings = settings
        self.out = settings.out
        self.progress = progress
        self.router_port = free_port()
        self.api_port = free_port()
        self.proc: subprocess.Popen[bytes] | None = None
        self.record: RunRecord | None = None
        self.grids: list[GridSnapshot] = []
        self.faults = FaultSchedule(settings.faults)
        self.dropped = 0
        self.services_end: list[dict[str, Any]] = []
        self.wire: WireRecorder | None = None
        """The run.mcap recorder (``settings.record``)."""
        """GET /services just before the stack stops (restarts, alive, counters)."""
        self._api = f"http://127.0.0.1:{self.api_port}"

    def check_resume(self) -> None:
        """Refuse a ``resume_map`` that is no snapshot or of another scenario, before
        anything starts (SnapshotHeaderError naming both scenarios).
        """
        path = self.settings.resume_map
        if path is not None:
            check_resume(read_header(path), map_identity(self.scenario), path)

    def _start_stack(self) -> None:
        self.check_resume()
        self.out.mkdir(parents=True, exist_ok=True)
        text = stack_toml(
            self.settings,
            self.scenario,
            self.out,
            self.router_port,
            self.api_port,
            available_services(),
        )
        stack_file = self.out / "stack.toml"
        stack_file.write_text(text)
        with (self.out / "stack.log").open("wb") as logf:  # the child keeps its own copy
            self.proc = subprocess.Popen(
                [sys.executable, "-m", "services.supervisor", "--stack", str(stack_file)],
                stdout=logf,
                stderr=subprocess.STDOUT,
                start_new_session=True,
            )

    def _wire_recorder(self, bus: Bus) -> WireRecorder:
        """run.mcap: every key but diag/, with the scenario and settings as metadata."""
        meta = {
            "scenario": self.scenario.name,
            "settings": self.settings.model_dump_json(),
            "service_settings": json.dumps(
                service_settings(self.settings, self.scenario, self.out)
            ),
        }
        return WireRecorder(
            bus,
            self.out / "run.mcap",
            metadata={"semnav.run": meta},
            settings=RecorderSettings(overwrite=True),
            clock=self.settings.clock,
        ).start()

    def _wait_ready(self) -> None:
        deadline = time.monotonic() + self.settings.ready_timeout
        url = f"http://127.0.0.1:{self.api_port}/health"
        while time.monotonic() < deadline:
            if self.proc is not None and self.proc.poll() is not None:
                raise RuntimeError(
                    f"the stack exited ({self.proc.returncode}); see {self.out / 'stack.log'}"
                )
            with contextlib.suppress(httpx.HTTPError):  # the API is not up yet
                if httpx.get(url, timeout=1.0).json().get("ready"):
                    return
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
        goal = GoalMsg(
            x=sc.goal.position[0],
            y=sc.goal.position[1],
            theta=sc.goal.heading,
            tolerance=sc.goal.tolerance,
        )
        rec = RunRecord(
            robot_radius=sc.robot.radius, goal=(goal.x, goal.y), goal_tolerance=sc.goal.tolerance
        )
        self.record = rec
        self._start_stack()
        bus: Bus | None = None
        try:
            self._wait_ready()
            bus = open_bus("runner", BusConfig(connect=[f"tcp/127.0.0.1:{self.router_port}"]))
            if self.settings.record:
                self.wire = self._wire_recorder(bus)
            recorder = Recorder(bus, rec, RunJudge(sc.goal, self.settings.progress))
            goal_pub = bus.publisher(GOAL)
            control = bus.publisher(SIM_CONTROL)
            bus.start()
            self._drive(bus, recorder, goal_pub, control, goal, rec)
            if self.wire is not None:
                self._drain(bus, self.wire, control)
            self.services_end = self._services()
        finally:
            if self.wire is not None:
                self.wire.stop()
            if bus is not None:
                bus.close()
            self._stop_stack()
        self.grids = recorder.grids
        self.dropped = recorder.dropped()
        return self._write(rec, recorder.grids, recorder.last_grid)

    def _drain(
        self, bus: Bus, wire: WireRecorder, control: Any, timeout: float = DRAIN_TIMEOUT
    ) -> None:
        """Before run.mcap is closed: pause the clock so that no new frame starts, then
        wait (at most ``timeout`` s of wall time) until the file holds the whole chain of
        its newest frame (observations, pose, library, grid, path, command) and no new
        frame has come for ``DRAIN_QUIET`` s (the step in flight when the pause arrived
        still publishes its frame), so that a replay of the frames meets no frame the
        run left unanswered. The run's own record is cut already.
        """
        control.put(SimControl(action="pause"))
        deadline = time.monotonic() + timeout
        seen, since = wire.newest_frame.get(FRAME_KEY), time.monotonic()
        while time.monotonic() < deadline:
            newest = wire.newest_frame.get(FRAME_KEY)
            if newest != seen:
                seen, since = newest, time.monotonic()
            elif wire.answered() and time.monotonic() - since >= DRAIN_QUIET:
                return
            bus.wait(0.05)

    def _drive(
        self,
        bus: Bus,
        recorder: Recorder,
        goal_pub: Any,
        control: Any,
        goal: GoalMsg,
        rec: RunRecord,
    ) -> None:
        s = self.settings
        # the goal key is latched: the controller gets this goal from the bus's history even
        # if the put itself comes before the routes are set up, and so does a restarted one;
        # the short wait lets it arrive before the clock starts
        goal_pub.put(goal)
        bus.wait(0.3)
        rec.start_wall = time.time()
        started = time.monotonic()
        last_print = last_look = 0.0
        last_resume = started
        simulator = self._row("simulator", self._services()) or {}
        while True:
            now = time.monotonic()
            # the start's resume may reach the simulator before its subscription: again
            # until frames come (never for a restarted simulator: that ends the run)
            if not rec.truth and now - last_resume > RESUME_AFTER:
                control.put(SimControl(action="resume"))
                last_resume = now
            if now - last_look > SERVICES_POLL and simulator:
                last_look = now
                row = self._row("simulator", self._services()) or {}
                if row and (
                    row.get("restarts", 0) > simulator.get("restarts", 0)
                    or row.get("pid") not in (None, simulator.get("pid"))
                ):
                    recorder.restarted = recorder.restarted or (
                        f"the supervisor restarted the simulator (pid {simulator.get('pid')} "
                        f"-> {row.get('pid')}, restarts {row.get('restarts')})"
                    )
            if rec.truth:
                for ev in self.faults.due(rec.truth[-1].t):
                    self._inject(ev, rec.truth[-1])
            if self.faults.awaiting_recovery():
                self._check_recovery()
            end = recorder.poll()
            if recorder.restarted is not None:
                end = SIMULATOR_RESTARTED
                rec.end_time = rec.truth[-1].t if rec.truth else 0.0
                rec.events.append(
                    {
                        "t": rec.end_time,
                        "kind": SIMULATOR_RESTARTED,
                        "object": None,
                        "reason": recorder.restarted,
                    }
                )
                log.error(
                    "invalid run: %s; the new simulator starts its scenario again "
                    "from t = 0 while the rest of the stack keeps its state",
                    recorder.restarted,
                )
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
        if rec.end_reason != SIMULATOR_RESTARTED:
            recorder.finish()
            recorder.judge_rest()
            assert recorder.judge is not None
            verdict = recorder.judge.final(rec.end_reason, rec.end_time)
            rec.end_reason, rec.end_time, rec.stuck_for = (
                verdict.end_reason,
                verdict.end_time,
                verdict.stuck_for,
            )
        else:
            self._await_simulator()
        rec.end_wall = time.time()
        if self.progress:
            self._print_progress(recorder, rec)
            print(file=sys.stderr)

    def _await_simulator(self, timeout: float = RESTART_WAIT) -> None:
        """After a simulator restart: wait (bounded) until the new one holds its token,
        so that run.json's services and faults show the stack as it came back (it stays
        paused: its world is not this run's).
        """
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self.faults.awaiting_recovery():
                self._check_recovery()
            row = self._row("simulator", self._services()) or {}
            if row.get("alive") and not self.faults.awaiting_recovery():
                return
            time.sleep(0.2)
        log.warning("the restarted simulator did not come up within %.0f s", timeout)

    # -- faults ------------------------------------------------------------------------
    def _services(self) -> list[dict[str, Any]]:
        try:
            rows: list[dict[str, Any]] = httpx.get(
                f"{self._api}/services", timeout=API_TIMEOUT
            ).json()
        except (httpx.HTTPError, ValueError) as exc:
            log.warning("GET /services failed: %s", exc)
            return []
        return rows

    def _row(self, name: str, rows: list[dict[str, Any]]) -> dict[str, Any] | None:
        return next((r for r in rows if r.get("name") == name), None)

    def _inject(self, ev: FaultEvent, at: TruthRow) -> None:
        """One fault through the supervisor's HTTP API."""
        spec = ev.spec
        params: dict[str, float | int] = {}
        if spec.action == "freeze":
            assert spec.seconds is not None
            params = {"seconds": spec.seconds}
        elif spec.action == "delay":
            assert spec.ms is not None and spec.seconds is not None
            params = {"ms": spec.ms, "seconds": spec.seconds}
        url = f"{self._api}/services/{spec.service}/{spec.action}"
        ev.injected_sim, ev.injected_frame = at.t, at.frame_seq
        ev.pid_before = (self._row(spec.service, self._services()) or {}).get("pid")
        try:
            r = httpx.post(url, params=params, timeout=API_TIMEOUT)
        except httpx.HTTPError as exc:
            ev.error = f"{type(exc).__name__}: {exc}"
        else:
            if r.status_code != 200:
                ev.error = f"HTTP {r.status_code}: {r.text[:200]}"
        ev.injected_wall = time.time()  # the signal is delivered when the API answers
        if ev.error is not None:
            log.error("fault %s not injected: %s", spec.label, ev.error)
        else:
            log.info("fault injected: %s (frame %d)", spec.label, at.frame_seq)

    def _check_recovery(self) -> None:
        """A kill is over when the service holds its liveliness token under a new pid, a
        freeze when it is resumed and alive, a delay when its seconds are over.
        """
        rows = self._services()
        now = time.time()
        for ev in self.faults.awaiting_recovery():
            row = self._row(ev.spec.service, rows)
            if row is None:
                continue
            due = ev.recovery_due()
            if ev.spec.action == "kill":
                back = row["alive"] and row["pid"] is not None and row["pid"] != ev.pid_before
            elif ev.spec.action == "freeze":
                back = due is not None and now >= due and row["state"] != "frozen" and row["alive"]
            else:
                back = due is not None and now >= due
            if back:
                ev.recovered_wall, ev.pid_after = now, row["pid"]
                log.info(
                    "recovered from %s after %.2f s", ev.spec.label, now - (ev.injected_wall or now)
                )

    def _print_progress(self, recorder: Recorder, rec: RunRecord) -> None:
        if not rec.truth:
            print("\rwaiting for the first frame...", end="", file=sys.stderr, flush=True)
            return
        t = rec.truth[-1]
        dist = math.hypot(t.x - rec.goal[0], t.y - rec.goal[1])
        print(
            f"\rt = {t.t:6.1f} s   distance to goal {dist:5.2f} m   clearance "
            f"{t.clearance:5.2f} m   controller {recorder.last_status:12s}   "
            f"collisions {t.collisions}",
            end="",
            file=sys.stderr,
            flush=True,
        )

    def _write(
        self, rec: RunRecord, grids: list[GridSnapshot], last_grid: GridSnapshot | None
    ) -> dict[str, Any]:
        s = self.settings
        settings = {
            "scenario": self.scenario.name,
            "map": s.map,
            "controller": s.controller,
            "planner": s.planner,
            "gamma": s.gamma,
            "clock": s.clock,
            "seed": s.seed,
            "max_time": s.max_time,
            "services": sorted(available_services()),
        }
        result = summary(rec, settings)
        result["valid"] = rec.end_reason not in INVALID_END_REASONS
        result["invalid_reason"] = (
            None
            if result["valid"]
            else next(
                (e["reason"] for e in reversed(rec.events) if e["kind"] == rec.end_reason), ""
            )
        )
        if s.faults:
            settings["faults"] = [f.model_dump() for f in s.faults]
            for ev in self.faults.events:  # the window ends at the first fresh output
                if ev.spec.action in ("kill", "freeze"):
                    ev.fresh_wall = first_output_after(
                        output_walls(ev.spec.service, rec), ev.injected_wall
                    )
            result["faults"] = [
                fault_report(ev, rec.truth, rec.libraries) for ev in self.faults.events
            ]
        result["recorder_dropped"] = self.dropped
        result["services"] = {
            r["name"]: {
                "restarts": r["restarts"],
                "alive": r["alive"],
                "state": r["state"],
                "counters": (r.get("last_status") or {}).get("counters", {}),
            }
            for r in self.services_end
        }
        (self.out / "run.json").write_text(json.dumps(result, indent=2))
        if rec.paths:
            (self.out / "paths.json").write_text(json.dumps(rec.paths))
        write_csvs(rec, self.out)
        title = (
            f"{self.scenario.name}: {s.map} map, {s.controller} controller, "
            f"gamma {s.gamma} ({rec.end_reason})"
        )
        if last_grid is not None:
            np.savez_compressed(
                self.out / "grid_final.npz",
                h=last_grid.h,
                object_id=np.asarray(last_grid.object_id),
                origin=np.array(last_grid.origin),
                resolution=last_grid.resolution,
                t=last_grid.t,
            )
        top_down(rec, last_grid, self.out / "top_down.png", title)
        if grids:
            regions_over_time(rec, grids, self.out / "regions.png", title)
        if rec.objects:
            consistency_plot(rec, self.out / "consistency.png", title)
        return result
