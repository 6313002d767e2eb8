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

import json
import logging
import math
import sys
import time
from typing import Any

from schemas.classes import load_class_table
from schemas.keys import GOAL, SIM_CONTROL
from schemas.messages import Goal as GoalMsg
from schemas.messages import SimControl
from schemas.snapshot import check_resume, read_header
from services.bus import Bus, BusConfig, open_bus
from services.foundation.scenario import Scenario, load_scenario
from services.foundation.stack_process import StackProcess, free_port
from services.recorder import FRAME_KEY, RecorderSettings
from services.recorder import Recorder as WireRecorder
from services.runner.capture import RunCapture
from services.runner.config import RunSettings
from services.runner.faults import FaultSchedule
from services.runner.figures import GridSnapshot
from services.runner.outputs import SIMULATOR_RESTARTED, write_outputs
from services.runner.progress import RunJudge
from services.runner.record import RunRecord
from services.runner.shared import SharedStack
from services.runner.stack import (
    available_services,
    dashboard_port,
    map_identity,
    resolve_settings,
    service_settings,
    stack_toml,
)
from services.runner.supervision import SupervisorApi, service_row

log = logging.getLogger("semnav.run")
RESTART_WAIT = 30.0  # s of wall time a run that ends on a restart waits for the simulator
SERVICES_POLL = 0.5  # s of wall time between looks at the supervisor's view of the simulator
DRAIN_TIMEOUT = 5.0  # s of wall time a recorded run waits for its last frame's chain
DRAIN_QUIET = 0.5  # s of wall time without a new frame before run.mcap is closed
RESUME_AFTER = 1.0  # s of wall time without truth before the clock's resume is re-sent


class Run:
    """Orchestrates one run; ``execute()`` returns the run.json summary."""

    def __init__(
        self, settings: RunSettings, progress: bool = True, shared: SharedStack | None = None
    ) -> None:
        """Raises ScenarioError or ClassTableError for a bad scenario or class table.

        With ``shared``, the run resets that running stack (Reset/1) instead of starting
        and stopping a stack of its own; the trajectory is the same.
        """
        table = None if settings.classes is None else load_class_table(settings.classes)
        self.scenario: Scenario = load_scenario(settings.scenario, table)
        settings = resolve_settings(settings, self.scenario)  # the scenario's defaults
        if shared is None:
            settings = dashboard_port(settings, free_port())
        self.settings = settings
        self.out = settings.out
        self.progress = progress
        self.shared = shared
        self.router_port = free_port() if shared is None else shared.router_port
        self.api_port = free_port() if shared is None else shared.api_port
        self.stack: StackProcess | None = None
        """The supervisor running the run's stack (once started)."""
        self.record: RunRecord | None = None
        self.grids: list[GridSnapshot] = []
        self.faults = FaultSchedule(settings.faults)
        self.dropped = 0
        self.services_end: list[dict[str, Any]] = []
        """GET /services just before the stack stops (restarts, alive, counters)."""
        self.wire: WireRecorder | None = None
        """The run.mcap recorder (``settings.record``)."""
        self.supervisor = SupervisorApi(f"http://127.0.0.1:{self.api_port}")

    def check_resume(self) -> None:
        """Refuse a ``resume_map`` of another scenario, before anything starts.

        Refuse a ``resume_map`` that is no snapshot or of another scenario, before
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
        stack_file.write_text(text)  # on a shared stack: what a fresh one would have run
        if self.shared is not None:
            self.shared.reset(service_settings(self.settings, self.scenario, self.out))
            return
        self.stack = StackProcess(stack_file, self.out / "stack.log", self.api_port)
        self.stack.start()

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
        if self.shared is not None:
            return  # the reset waited for every service
        assert self.stack is not None
        self.stack.wait_ready(self.settings.ready_timeout)
        dash = self.settings.set.get("dashboard", {})
        if self.progress and self.settings.dashboard:
            host, port = dash.get("host", "127.0.0.1"), dash.get("port")
            print(f"dashboard on http://{host}:{port}", file=sys.stderr, flush=True)

    def _stop_stack(self) -> None:
        if self.stack is not None:
            self.stack.stop()

    def execute(self) -> dict[str, Any]:
        """Run the scenario on a fresh stack and write the results; the run.json summary."""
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
        bus: Bus | None = None
        try:
            self._start_stack()
            self._wait_ready()
            bus = open_bus("runner", BusConfig(connect=[f"tcp/127.0.0.1:{self.router_port}"]))
            if self.settings.record:
                self.wire = self._wire_recorder(bus)
            recorder = RunCapture(bus, rec, RunJudge(sc.goal, self.settings.progress))
            goal_pub = bus.publisher(GOAL)
            control = bus.publisher(SIM_CONTROL)
            bus.start()
            self._drive(bus, recorder, goal_pub, control, goal, rec)
            if self.wire is not None:
                self._drain(bus, self.wire, control)
            self.services_end = self.supervisor.services()
        finally:
            if self.wire is not None:
                self.wire.stop()
            if bus is not None:
                bus.close()
            self.supervisor.close()
            self._stop_stack()
        self.grids = recorder.grids
        self.dropped = recorder.dropped()
        return write_outputs(
            self.out,
            self.scenario.name,
            self.settings,
            sorted(available_services()),
            rec,
            self.faults,
            self.dropped,
            self.services_end,
            recorder.grids,
            recorder.last_grid,
        )

    def _drain(
        self, bus: Bus, wire: WireRecorder, control: Any, timeout: float = DRAIN_TIMEOUT
    ) -> None:
        """Before run.mcap is closed: pause the clock and wait for the newest chain.

        Before run.mcap is closed: pause the clock so that no new frame starts, then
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
        recorder: RunCapture,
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
        simulator = service_row("simulator", self.supervisor.services()) or {}
        while True:
            now = time.monotonic()
            # the start's resume may reach the simulator before its subscription: again
            # until frames come (never for a restarted simulator: that ends the run)
            if not rec.truth and now - last_resume > RESUME_AFTER:
                control.put(SimControl(action="resume"))
                last_resume = now
            if now - last_look > SERVICES_POLL and simulator:
                last_look = now
                row = service_row("simulator", self.supervisor.services()) or {}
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
                    self.supervisor.inject(ev, rec.truth[-1])
            if self.faults.awaiting_recovery():
                self.supervisor.check_recovery(self.faults)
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
        """After a simulator restart: wait (bounded) until the new one is alive.

        After a simulator restart: wait (bounded) until the new one holds its token,
        so that run.json's services and faults show the stack as it came back (it stays
        paused: its world is not this run's).
        """
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self.faults.awaiting_recovery():
                self.supervisor.check_recovery(self.faults)
            row = service_row("simulator", self.supervisor.services()) or {}
            if row.get("alive") and not self.faults.awaiting_recovery():
                return
            time.sleep(0.2)
        log.warning("the restarted simulator did not come up within %.0f s", timeout)

    def _print_progress(self, recorder: RunCapture, rec: RunRecord) -> None:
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
