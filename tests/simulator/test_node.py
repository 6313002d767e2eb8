"""The simulator's bus shell on a fake bus: lockstep, timeouts, message contents."""

from __future__ import annotations

import threading
from collections.abc import Iterator
from types import SimpleNamespace

import numpy as np
import pytest

from schemas.keys import CMD_VEL, SIM_CONTROL, SIM_EVENTS, SIM_FRAME, SIM_TRUTH
from schemas.messages import GroundTruth, SimControl
from services.bus import FakeBus, FakeHub
from services.runtime import build_settings
from services.simulator.config import SimulatorSettings
from services.simulator.node import SimulatorNode
from tests.node_harness import NodeHarness
from tests.schemas.samples import velocity_command
from tests.util import wait_for

SMALL = ["camera.width=64", "camera.height=48", "lockstep_timeout=0.3"]


class Sim(NodeHarness[SimulatorNode]):
    """A simulator node on the fake hub, and the queues and commands of a fake controller."""

    def __init__(self, overrides: list[str]) -> None:
        settings = build_settings(SimulatorSettings, None, overrides)
        super().__init__("simulator", lambda bus: SimulatorNode(bus, settings))
        controller = self.peer("controller")
        self.frames = controller.queue(SIM_FRAME, maxlen=1000)
        self.truth = controller.queue(SIM_TRUTH, maxlen=1000)
        self.events = controller.queue(SIM_EVENTS, maxlen=1000)

    def answer(self, n: int, v: tuple[float, float, float]) -> None:
        self.publish(
            "controller",
            CMD_VEL,
            velocity_command(*v, pose_seq=n, frame_seq=n),
        )

    def drive(self, commands: list[tuple[float, float, float]]) -> list[GroundTruth]:
        """Answer frame n with commands[n]; returns the truth of frames 0..len."""
        for n, v in enumerate(commands):
            f = wait_for(self.frames.take, 10.0, f"frame {n}")
            assert f.seq == n and f.frame_seq == n
            self.answer(n, v)
        wait_for(lambda: len(self.truth) > len(commands), 10.0, "last truth")
        return self.truth.drain()[: len(commands) + 1]


@pytest.fixture
def commands() -> Iterator[list[tuple[float, float, float]]]:
    rng = np.random.default_rng(3)
    yield [tuple(rng.uniform([-0.1, -0.3, -0.5], [0.5, 0.3, 0.5])) for _ in range(12)]


def test_lockstep_applies_the_command_of_each_frame(
    commands: list[tuple[float, float, float]],
) -> None:
    with Sim(SMALL) as h:
        truth = h.drive(commands)
    xs = np.array([[t.robot.x, t.robot.y] for t in truth])
    steps = np.diff(xs, axis=0)
    expected = np.array([[vx, vy] for vx, vy, _ in commands]) * 0.2
    np.testing.assert_allclose(steps, expected, atol=1e-9)
    assert [t.stamp for t in truth] == pytest.approx([0.2 * k for k in range(len(truth))])
    assert h.counter("late_steps") == 0


def test_lockstep_runs_are_identical_for_the_same_seed(
    commands: list[tuple[float, float, float]],
) -> None:
    runs = []
    for _ in range(2):
        with Sim([*SMALL, "seed=11"]) as h:
            truth = h.drive(commands)
            runs.append([(t.robot.x, t.robot.y, t.robot.theta) for t in truth])
    assert runs[0] == runs[1]


def test_missing_command_times_out_to_zero_velocity() -> None:
    with Sim(SMALL) as h:
        f0 = wait_for(h.frames.take, 10.0, "frame 0")
        # no answer for frame 0: after lockstep_timeout the step applies zero
        f1 = wait_for(h.frames.take, 10.0, "frame 1")
        assert (f0.seq, f1.seq) == (0, 1)
        h.answer(0, (0.5, 0.0, 0.0))  # late: for a frame already stepped, must be ignored
        h.answer(1, (0.0, 0.0, 0.0))
        wait_for(lambda: h.counter("stale_commands") >= 1, 10.0, "stale count")
        truth = h.truth.drain()
    assert h.counter("late_steps") >= 1
    assert truth[1].robot.x == truth[0].robot.x


def test_frame_carries_camera_and_masks() -> None:
    with Sim(SMALL) as h:
        f = wait_for(h.frames.take, 10.0, "frame 0")
    assert f.depth.shape == (48, 64) and f.rgb.shape == (48, 64, 3)
    assert f.camera.width == 64 and f.camera.T_base_camera.shape == (4, 4)
    cam = h.node.world.camera  # the published intrinsics and mount are the world's camera
    for name in ("width", "height", "fx", "fy", "cx", "cy"):
        assert getattr(f.camera, name) == getattr(cam, name), name
    np.testing.assert_array_equal(f.camera.T_base_camera, cam.T_base_camera)
    ids = {i.instance_id for i in f.instances}
    assert ids == set(np.unique(f.instance[f.instance >= 0]).tolist())
    assert np.isfinite(f.depth).all() and (f.depth >= 0).all()


def test_sim_control_pauses_resumes_and_triggers_events() -> None:
    with Sim([*SMALL, "scenario=scene_change", "clock=realtime", "rate=50"]) as h:
        wait_for(lambda: len(h.frames) >= 2, 10.0, "frames flowing")
        h.publish("controller", SIM_CONTROL, SimControl(action="pause"))
        wait_for(lambda: h.counter("control.pause") == 1, 10.0, "pause handled")
        h.frames.drain()
        before = h.node.world.time
        h.publish("controller", SIM_CONTROL, SimControl(action="trigger_event"))
        wait_for(lambda: h.counter("control.trigger_event") == 1, 10.0, "trigger")
        assert h.node.world.time == before and len(h.frames) == 0  # paused: no steps
        h.publish("controller", SIM_CONTROL, SimControl(action="resume"))
        started = wait_for(
            lambda: [e for e in h.events.drain() if e.kind == "object_move_started"],
            10.0,
            "the push",
        )
        # already started: rejected, with the reason
        h.publish("controller", SIM_CONTROL, SimControl(action="trigger_event", event=0))
        wait_for(lambda: h.counter("control_rejected") == 1, 10.0, "rejection")
        assert (h.bus.status.last_error or "").startswith("control rejected: ")
    assert started[0].stamp < 1.0  # scripted at 3 s, triggered at once


class FakeWall:
    """A monotonic clock that moves only when the loop waits (or a stall is played)."""

    def __init__(self, t: float) -> None:
        self.t = t

    def monotonic(self) -> float:
        return self.t


class StopAfter(threading.Event):
    """A stop event whose waits advance the fake clock; set once ``steps`` are taken."""

    def __init__(self, wall: FakeWall, steps: list[float], n: int) -> None:
        super().__init__()
        self.wall, self.steps, self.n = wall, steps, n

    def is_set(self) -> bool:
        return len(self.steps) >= self.n

    def wait(self, timeout: float | None = None) -> bool:
        self.wall.t += timeout or 0.0
        return self.is_set()


def test_realtime_drops_the_steps_missed_in_a_stall(monkeypatch: pytest.MonkeyPatch) -> None:
    wall = FakeWall(100.0)
    monkeypatch.setattr("services.simulator.node.time", SimpleNamespace(monotonic=wall.monotonic))
    settings = build_settings(SimulatorSettings, None, [*SMALL, "clock=realtime", "rate=4"])
    bus = FakeBus("simulator", FakeHub())
    bus.start()
    node = SimulatorNode(bus, settings)
    steps: list[float] = []  # the fake wall time of each step, s
    publish_frame, step = node.publish_frame, node.step

    def stalling_publish() -> int:
        n = publish_frame()
        if n == 3:
            wall.t += 5.0  # the process is frozen for 5 s before it can step frame 3
        return n

    def timed_step(cmd: tuple[float, float, float], n: int) -> None:
        steps.append(wall.t)
        step(cmd, n)

    monkeypatch.setattr(node, "publish_frame", stalling_publish)
    monkeypatch.setattr(node, "step", timed_step)
    try:
        node.run(StopAfter(wall, steps, 7))
    finally:
        node.close()
        bus.close()
    # one step at once after the stall, then on the 0.25 s schedule again (the old loop
    # stepped 20 times at 105.75 to catch up)
    assert steps == [100.25, 100.5, 100.75, 105.75, 106.0, 106.25, 106.5]
    assert bus.status.get("skipped_steps") == 19
