"""The simulated world: a PyBullet scene, an omnidirectional robot and its RGB-D camera.

Pure of any bus: the node shell calls :meth:`SimWorld.step`, :meth:`SimWorld.render`,
:meth:`SimWorld.truth` and :meth:`SimWorld.odometry` and publishes what they return. The
pieces live beside it: the bodies in :mod:`.scene`, the camera in :mod:`.camera`, the
robot's motion and odometry in :mod:`.motion`, the scripted moves in :mod:`.events`.

Frames and units: world frame x, y on the floor, z up (m); headings in rad counter-
clockwise from +x. The base frame sits on the floor under the robot's centre, x forward
(along theta), y left, z up. The camera frame is OpenCV's: x right, y down, z forward.

Robot model: a single integrator ``[x, y, theta] += dt * clip([vx, vy, omega])`` with
world-frame velocities. Its footprint is a disk of the scenario's radius; collisions are
computed exactly in 2D against the objects' box footprints (the robot has no PyBullet body,
so the camera never sees it). Contact policy: the robot stops at contact. A step whose
motion would make the disk overlap an object is cut at the contact point (found by
bisection along the step) and the robot stays there; motion that does not deepen an
existing overlap (e.g. after an object was pushed into the robot) is allowed.

Determinism: nothing here reads a clock. Depth noise and odometry drift draw from two
independent numpy generators spawned from ``settings.seed``, so the same seed and the
same command sequence give the same truth, odometry and depth noise, and rendering or
not does not change the odometry.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from types import TracebackType
from typing import Literal, Self

import numpy as np
from numpy.typing import NDArray

from schemas.classes import Stationarity
from services.foundation.arrays import FloatArray
from services.foundation.boxes import disk_clearance
from services.foundation.camera import PinholeCamera
from services.foundation.scenario import Scenario
from services.foundation.se2 import Pose2, wrap_angle
from services.simulator import events
from services.simulator.camera import DepthCamera, close_client, open_client
from services.simulator.config import SimulatorSettings
from services.simulator.errors import SimulatorError
from services.simulator.motion import Odometry, clip_command, move_until_contact
from services.simulator.scene import Scene

EventKind = Literal["object_move_started", "object_moved", "collision", "scenario_end"]


@dataclass(frozen=True)
class InstanceLabel:
    """One instance of a frame's mask."""

    instance_id: int
    class_name: str


@dataclass(frozen=True)
class RenderedFrame:
    """One RGB-D frame as seen from the robot's camera at :attr:`time`."""

    time: float
    """simulation time, s"""
    rgb: NDArray[np.uint8]
    """uint8 (H,W,3)"""
    depth: NDArray[np.float32]
    """float32 (H,W): metres along the optical axis (z), noisy; 0 = no return; finite"""
    instance: NDArray[np.int32]
    """int32 (H,W): instance id (= object index in the scenario), -1 = floor / nothing"""
    instances: list[InstanceLabel]
    """the instances present in ``instance``, ascending id"""
    intrinsics: PinholeCamera
    """pinhole intrinsics (px) and mount ``T_base_camera`` of the images"""
    T_base_camera: FloatArray
    """float64 (4,4): camera pose in the base frame (a copy of the camera's mount)"""
    T_world_camera: FloatArray
    """float64 (4,4): true camera pose in the world (truth, not for perception)"""


@dataclass(frozen=True)
class ObjectTruth:
    """Ground truth of one object (an oriented box standing on the floor)."""

    instance_id: int
    name: str
    class_name: str
    stationarity: Stationarity
    position: tuple[float, float, float]
    """box centre [x, y, z], m (z = half the height)"""
    heading: float
    """yaw, rad"""
    size: tuple[float, float, float]
    """[sx, sy, sz] in the box's own frame, m"""


@dataclass(frozen=True)
class TruthState:
    """Ground truth at :attr:`time` (for evaluation; no service may steer on it)."""

    time: float
    robot: Pose2
    objects: list[ObjectTruth]
    collisions: int
    """rising edges of contact so far"""
    in_collision: bool
    """in contact now (clearance <= contact_tolerance) or blocked on the last step"""
    clearance: float
    """robot disk boundary to the nearest object surface, m; <= 0 when touching/overlapping"""
    nearest_object: int
    """instance id attaining :attr:`clearance`"""
    ended: str | None
    """None while running, else "goal_reached" or "timeout\""""


@dataclass(frozen=True)
class SimEventRecord:
    """Something that happened, matching the wire's SimEvent/1."""

    time: float
    """simulation time, s"""
    kind: EventKind
    object_name: str | None
    """object concerned, if any"""
    position: tuple[float, float, float] | None
    """object centre for moves, robot position (z = 0) for collisions and the end, m"""
    reason: str = ""
    """for scenario_end: "goal_reached" or "timeout"; otherwise a short description"""


class SimWorld:
    """One simulated scene with its own PyBullet client (DIRECT mode).

    Args:
        scenario: the validated scene.
        settings: camera, noise, limits, seed...; ``settings.scenario`` is not read here.

    Several worlds may live in one process; each talks only to its own client.
    """

    def __init__(self, scenario: Scenario, settings: SimulatorSettings) -> None:
        self.scenario = scenario
        self.settings = settings
        seeds = np.random.SeedSequence(settings.seed).spawn(3)  # the first two as before
        self._rng_depth = np.random.default_rng(seeds[0])
        x0, y0, th0 = scenario.robot.start
        self._pose = Pose2(x0, y0, wrap_angle(th0))
        self._odometry = Odometry(
            self._pose,
            settings.odometry,
            np.random.default_rng(seeds[1]),
            np.random.default_rng(seeds[2]),
        )

        self._client = open_client(settings.renderer)
        self.renderer_used: Literal["tiny", "egl"] = self._client.renderer
        self._open = True

        self._time = 0.0
        self._radius = scenario.robot.radius
        self._collisions = 0
        self._in_collision = False
        self._ended: str | None = None
        self._pending: list[SimEventRecord] = []

        self._scene = Scene(self._client.id, scenario)
        self._moves = events.schedule(scenario)
        self._camera = DepthCamera(self._client, settings.camera)
        self.camera: PinholeCamera = self._camera.model
        """Pinhole intrinsics (``u = fx X/Z + cx``, OpenCV) and mount of the images."""

        self._pending += self._update_objects()
        self._pending += self._update_contact(blocked=False)

    @property
    def time(self) -> float:
        """Simulation time, s (the sum of the dt of every step so far)."""
        return self._time

    @property
    def ended(self) -> str | None:
        """None while running, else why the scenario ended ("goal_reached" / "timeout")."""
        return self._ended

    def step(
        self, cmd: tuple[float, float, float], dt: float | None = None
    ) -> list[SimEventRecord]:
        """Advance by ``dt`` (default ``settings.dt``) under a world-frame velocity command.

        Args:
            cmd: (vx, vy, omega) in m/s, m/s, rad/s, world frame; each is clipped to the
                settings' velocity limits.
            dt: step length, s.

        Returns:
            The events of this step, in order: object moves, collisions, scenario end.
            Stepping goes on after the end (the end is reported once).
        """
        dt = self.settings.dt if dt is None else dt
        if not (math.isfinite(dt) and dt > 0.0):
            raise SimulatorError(f"dt: must be a finite positive number of seconds, got {dt}")
        if len(cmd) != 3 or not all(math.isfinite(c) for c in cmd):
            raise SimulatorError(f"cmd: must be three finite numbers (vx, vy, omega), got {cmd}")
        vx, vy, omega = clip_command(cmd, self.settings.limits)

        records, self._pending = self._pending, []
        self._time += dt
        records += self._update_objects()
        old = self._pose
        moved, blocked = move_until_contact(old, vx * dt, vy * dt, self._radius, self.clearance_at)
        self._pose = Pose2(moved.x, moved.y, wrap_angle(old.theta + omega * dt))
        self._odometry.advance(old, self._pose, dt)
        records += self._update_contact(blocked)
        records += self._check_end()
        return records

    def render(self) -> RenderedFrame:
        """Render RGB, noisy depth and the instance mask from the robot's camera now."""
        T_wc = self._pose.matrix() @ self.camera.T_base_camera
        rgb, depth, seg = self._camera.render(
            T_wc, self.settings.depth_noise_sigma, self._rng_depth
        )
        instance = self._scene.instances(seg)
        counts = np.bincount(instance.ravel() + 1, minlength=len(self.scenario.objects) + 1)
        instances = [
            InstanceLabel(int(i), self.scenario.objects[int(i)].class_name)
            for i in np.flatnonzero(counts[1:])
        ]
        return RenderedFrame(
            time=self._time,
            rgb=rgb,
            depth=depth,
            instance=instance,
            instances=instances,
            intrinsics=self.camera,
            T_base_camera=self.camera.T_base_camera.copy(),
            T_world_camera=T_wc,
        )

    def truth(self) -> TruthState:
        """Ground truth now: robot pose, objects, collisions and clearance."""
        clearance, nearest = self._clearance()
        objects = []
        for i, (obj, body) in enumerate(
            zip(self.scenario.objects, self._scene.bodies, strict=True)
        ):
            cx, cy, heading = self._scene.footprint(i)
            objects.append(
                ObjectTruth(
                    instance_id=i,
                    name=obj.name,
                    class_name=obj.class_name,
                    stationarity=self.scenario.classes.stationarity(obj.class_name),
                    position=(cx, cy, body.size[2] / 2.0),
                    heading=heading,
                    size=body.size,
                )
            )
        return TruthState(
            time=self._time,
            robot=self._pose,
            objects=objects,
            collisions=self._collisions,
            in_collision=self._in_collision,
            clearance=clearance,
            nearest_object=nearest,
            ended=self._ended,
        )

    def trigger_event(self, index: int | None = None) -> int:
        """Start scripted event ``index`` at the next step instead of at its scripted time.

        Args:
            index: the event (scripted-time order); default the next not yet started.

        Returns:
            The index of the triggered event.

        Raises:
            SimulatorError: no such event, or it has already started.
        """
        return events.trigger(self._moves, index, self._time)

    def odometry(self) -> Pose2:
        """Noisy dead-reckoning pose of the base, with this step's reading error.

        World frame; equals truth at t = 0. The reading error
        (``odometry.reading_sigma_*``) is fresh every step, not integrated.
        """
        return self._odometry.reading()

    def clearance_at(self, x: float, y: float) -> float:
        """Clearance (m) the robot disk would have at (x, y) with the objects as they are now."""
        return disk_clearance(x, y, self._radius, self._scene.boxes)[0]

    def close(self) -> None:
        """Release the PyBullet client; the world is unusable afterwards."""
        if self._open:
            close_client(self._client)
            self._open = False

    def __enter__(self) -> Self:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    # --- internals --------------------------------------------------------------------

    def _clearance(self) -> tuple[float, int]:
        return disk_clearance(self._pose.x, self._pose.y, self._radius, self._scene.boxes)

    def _update_objects(self) -> list[SimEventRecord]:
        """Apply the scripted moves at the current time (kinematic, linear interpolation)."""
        records: list[SimEventRecord] = []
        t = self._time
        for ev in self._moves:
            if not ev.due(t):
                continue
            name = self.scenario.objects[ev.index].name
            if ev.start is None:
                ev.start = self._scene.footprint(ev.index)
                spec = ev.spec
                records.append(
                    SimEventRecord(
                        t,
                        "object_move_started",
                        name,
                        self._scene.position(ev.index),
                        f"moving to {list(spec.move_to)} over {spec.duration} s",
                    )
                )
            self._scene.place(ev.index, *ev.pose_at(t))
            if ev.done:
                records.append(
                    SimEventRecord(t, "object_moved", name, self._scene.position(ev.index), "")
                )
        return records

    def _update_contact(self, blocked: bool) -> list[SimEventRecord]:
        """Update the contact state; a rising edge counts a collision."""
        clearance, nearest = self._clearance()
        now = blocked or clearance <= self.settings.contact_tolerance
        records: list[SimEventRecord] = []
        if now and not self._in_collision:
            self._collisions += 1
            name = self.scenario.objects[nearest].name
            records.append(
                SimEventRecord(
                    self._time,
                    "collision",
                    name,
                    (self._pose.x, self._pose.y, 0.0),
                    f"contact with {name} (clearance {clearance:.4f} m)",
                )
            )
        self._in_collision = now
        return records

    def _check_end(self) -> list[SimEventRecord]:
        if self._ended is not None:
            return []
        goal = self.scenario.goal
        dist = math.hypot(self._pose.x - goal.position[0], self._pose.y - goal.position[1])
        heading_ok = goal.heading is None or (
            abs(wrap_angle(self._pose.theta - goal.heading)) <= goal.heading_tolerance
        )
        if dist <= goal.tolerance and heading_ok:
            self._ended = "goal_reached"
        elif self._time >= self.settings.max_time - events.T_EPS:
            self._ended = "timeout"
        else:
            return []
        return [
            SimEventRecord(
                self._time,
                "scenario_end",
                None,
                (self._pose.x, self._pose.y, 0.0),
                self._ended,
            )
        ]
