"""The simulator's bus shell: frames, truth and events out; velocity commands in.

Clocks (docs/architecture.md, "How a frame travels to a command"):

* ``lockstep`` (the rule: `services.runtime.lockstep`): publish frame n, then wait for
  the VelocityCommand whose ``frame_seq == n`` (up to ``lockstep_timeout``); a command
  of another frame is counted in ``stale_commands`` and dropped; on timeout apply zero
  velocity and count a ``late_steps``. When no controller holds its liveliness token
  there is nobody to wait for: the step applies zero at ``rate`` Hz without waiting.
* ``realtime``: step every ``1 / rate`` s of wall time with the newest command, or zero
  if it arrived more than ``command_timeout`` ago. A loop that fell a period or more
  behind (a stall, an overrun) drops the missed steps instead of making them up in a
  burst, and counts them in ``skipped_steps`` (`services.simulator.clock`).

Either way the robot stops when commands stop. SimControl/1 on ``sim/control`` pauses
(no steps, no frames) and resumes the clock, and starts a scripted event now.
"""

from __future__ import annotations

import logging
import threading
import time
from dataclasses import asdict

from schemas.classes import ClassTableError, load_class_table
from schemas.keys import CMD_VEL, SIM_CONTROL, SIM_EVENTS, SIM_FRAME, SIM_TRUTH
from schemas.messages import (
    CameraInfo,
    Frame,
    GroundTruth,
    InstanceInfo,
    Pose,
    SimControl,
    SimEvent,
    TruthObject,
    VelocityCommand,
)
from services.bus import Bus, LivelinessView, Queue
from services.foundation.errors import ScenarioError
from services.foundation.scenario import load_scenario
from services.runtime import start_node
from services.runtime.lockstep import LockstepGate
from services.simulator.clock import next_deadline
from services.simulator.config import SimulatorSettings
from services.simulator.errors import SimulatorError
from services.simulator.world import RenderedFrame, SimEventRecord, SimWorld, TruthState

log = logging.getLogger("semnav.simulator")
ZERO = (0.0, 0.0, 0.0)


def frame_message(frame: RenderedFrame, odometry: Pose, seq: int) -> Frame:
    """The wire Frame of a rendered frame (the true camera pose is not sent)."""
    return Frame(
        stamp=frame.time,
        frame_seq=seq,
        rgb=frame.rgb,
        depth=frame.depth,
        instance=frame.instance,
        instances=[
            InstanceInfo(instance_id=x.instance_id, class_name=x.class_name)
            for x in frame.instances
        ],
        camera=CameraInfo(**asdict(frame.intrinsics)),  # the same fields (a copy of the mount)
        odometry=odometry,
    )


def truth_message(truth: TruthState, seq: int) -> GroundTruth:
    """The wire GroundTruth of frame ``seq`` (world frame, m, rad)."""
    return GroundTruth(
        stamp=truth.time,
        frame_seq=seq,
        robot=Pose(x=truth.robot.x, y=truth.robot.y, theta=truth.robot.theta),
        objects=[
            TruthObject(
                instance_id=o.instance_id,
                name=o.name,
                class_name=o.class_name,
                position=list(o.position),
                heading=o.heading,
                size=list(o.size),
            )
            for o in truth.objects
        ],
        collisions=truth.collisions,
        in_collision=truth.in_collision,
        clearance=truth.clearance,
    )


def event_message(ev: SimEventRecord, seq: int) -> SimEvent:
    """The wire SimEvent of a world event, stamped with the frame it happened after."""
    return SimEvent(
        stamp=ev.time,
        frame_seq=seq,
        kind=ev.kind,
        object_name=ev.object_name,
        position=None if ev.position is None else list(ev.position),
        reason=ev.reason,
    )


class SimulatorNode:
    """Owns the world and its publishers; ``run`` is the service loop."""

    def __init__(self, bus: Bus, settings: SimulatorSettings) -> None:
        self.bus = bus
        self.settings = settings
        table = None if settings.classes is None else load_class_table(settings.classes)
        self.scenario = load_scenario(settings.scenario, table)
        self.world = SimWorld(self.scenario, settings)
        self.pub_frame = bus.publisher(SIM_FRAME)
        self.pub_truth = bus.publisher(SIM_TRUTH)
        self.pub_events = bus.publisher(SIM_EVENTS)
        self.commands: Queue[VelocityCommand] = bus.queue(CMD_VEL)
        self.control: Queue[SimControl] = bus.queue(SIM_CONTROL)
        self.alive: LivelinessView = bus.liveliness()
        self.paused = settings.start_paused
        self._newest: tuple[VelocityCommand, float] | None = None  # realtime: (cmd, received)
        self.gate = LockstepGate()
        """Lockstep: the frame whose command the world waits for."""

    def describe(self) -> str:
        """The start-up line of the log."""
        s = self.settings
        return (
            f"scenario {self.scenario.name}, clock {s.clock}, "
            f"{s.camera.width:d}x{s.camera.height:d}"
        )

    def publish_frame(self) -> int:
        """Render and publish frame n and the truth at the same instant; returns n."""
        n = self.pub_frame.next_seq
        odo = self.world.odometry()
        frame = self.world.render()
        self.pub_frame.put(frame_message(frame, Pose(x=odo.x, y=odo.y, theta=odo.theta), n))
        self.pub_truth.put(truth_message(self.world.truth(), n))
        return n

    def wait_command(self, n: int, stop: threading.Event) -> tuple[float, float, float]:
        """Lockstep: the command for frame n, or zero after the timeout."""
        gate = self.gate
        gate.open(n, self.settings.lockstep_timeout)
        try:
            while not stop.is_set():
                for cmd in self.commands.drain():
                    if gate.answers(cmd.frame_seq):
                        return (cmd.vx, cmd.vy, cmd.omega)
                    self.bus.status.count("stale_commands")
                if not self.alive.is_alive("controller"):
                    stop.wait(1.0 / self.settings.rate)
                    self.bus.status.count("steps_without_controller")
                    return ZERO
                remaining = gate.remaining()
                if remaining <= 0:
                    self.bus.status.count("late_steps")
                    return ZERO
                self.bus.wait(min(remaining, 0.05))
            return ZERO
        finally:
            gate.close()

    def realtime_command(self) -> tuple[float, float, float]:
        """Realtime: the newest command, or zero once it is older than command_timeout."""
        now = time.monotonic()
        for cmd in self.commands.drain():
            self._newest = (cmd, now)
        if self._newest is None or now - self._newest[1] > self.settings.command_timeout:
            return ZERO
        c = self._newest[0]
        return (c.vx, c.vy, c.omega)

    def step(self, cmd: tuple[float, float, float], n: int) -> None:
        """Step the world with ``cmd`` (vx, vy m/s, omega rad/s) and publish its events."""
        for ev in self.world.step(cmd):
            self.pub_events.put(event_message(ev, n))
            if ev.kind == "scenario_end":
                log.info("scenario %s ended: %s", self.scenario.name, ev.reason)

    def handle_control(self) -> None:
        """Apply every pending SimControl/1 (pause, resume, trigger) in order."""
        for c in self.control.drain():
            if c.action == "pause":
                self.paused = True
            elif c.action == "resume":
                self.paused = False
            else:
                try:
                    index = self.world.trigger_event(c.event)
                except SimulatorError as exc:
                    self.bus.status.refuse("control", str(exc))
                    continue
                log.info("scripted event %d triggered now", index)
            self.bus.status.count(f"control.{c.action}")

    def run(self, stop: threading.Event) -> None:
        """The service loop: one frame per step, on the configured clock, until ``stop``."""
        period = 1.0 / self.settings.rate
        next_tick = time.monotonic()
        while not stop.is_set():
            try:
                self.handle_control()
                if self.paused:
                    self.bus.wait(0.1)
                    next_tick = time.monotonic()
                    continue
                n = self.publish_frame()
                if self.settings.clock == "lockstep":
                    cmd = self.wait_command(n, stop)
                else:
                    next_tick, skipped = next_deadline(next_tick, period, time.monotonic())
                    if skipped:
                        self.bus.status.count("skipped_steps", skipped)
                    stop.wait(max(0.0, next_tick - time.monotonic()))
                    cmd = self.realtime_command()
                self.step(cmd, n)
                self.bus.status.tick()
            except Exception as exc:  # keep the service up; the error is counted
                self.bus.status.error("step", exc)
                stop.wait(period)

    def close(self) -> None:
        """Release the world's renderer."""
        self.world.close()


def run(bus: Bus, settings: SimulatorSettings, stop: threading.Event) -> None:
    """Service entry point (`services.runtime.service_main`)."""
    try:
        node = SimulatorNode(bus, settings)
    except (ScenarioError, ClassTableError) as exc:
        log.error("%s", exc)
        raise SystemExit(2) from None
    try:
        start_node(bus, node, stop)
    finally:
        node.close()
