"""The simulated world: a PyBullet scene, an omnidirectional robot and its RGB-D camera.

Pure of any bus: the node shell calls :meth:`SimWorld.step`, :meth:`SimWorld.render`,
:meth:`SimWorld.truth` and :meth:`SimWorld.odometry` and publishes what they return.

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

import importlib.util
import math
from dataclasses import dataclass, field
from types import TracebackType
from typing import Literal, Self

import numpy as np
import pybullet as pb
from numpy.typing import NDArray

from schemas.classes import Stationarity
from services.foundation.boxes import disk_clearance
from services.foundation.scenario import EventSpec, Scenario
from services.foundation.se2 import wrap_angle
from services.simulator.config import SimulatorSettings
from services.simulator.errors import SimulatorError

EventKind = Literal["object_move_started", "object_moved", "collision", "scenario_end"]

_T_EPS = 1e-9  # s: tolerance on accumulated simulation time when comparing with event times
_BISECT_ITERS = 40  # halvings of a blocked motion segment (1 m / 2^40 ~ 1e-12 m)
_FLOOR_HALF = 50.0  # m: half side of the floor slab
_FLOOR_COLOR = (0.45, 0.45, 0.47)


@dataclass(frozen=True)
class Pose2D:
    """Planar pose of the robot base: x, y (m), theta (rad, wrapped to [-pi, pi))."""

    x: float
    y: float
    theta: float

    def as_dict(self) -> dict[str, float]:
        """``{"x", "y", "theta"}`` as the wire's pose."""
        return {"x": self.x, "y": self.y, "theta": self.theta}

    def matrix(self) -> NDArray[np.float64]:
        """float64 (4,4) ``T_world_base``."""
        c, s = math.cos(self.theta), math.sin(self.theta)
        T = np.eye(4)
        T[:2, :2] = [[c, -s], [s, c]]
        T[0, 3], T[1, 3] = self.x, self.y
        return T


@dataclass(frozen=True)
class CameraIntrinsics:
    """Pinhole intrinsics in pixels (pixel centres at integer coordinates, OpenCV)."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float

    def as_dict(self) -> dict[str, float | int]:
        """``{"width","height","fx","fy","cx","cy"}``."""
        return {
            "width": self.width,
            "height": self.height,
            "fx": self.fx,
            "fy": self.fy,
            "cx": self.cx,
            "cy": self.cy,
        }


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
    intrinsics: CameraIntrinsics
    T_base_camera: NDArray[np.float64]
    """float64 (4,4): camera pose in the base frame"""
    T_world_camera: NDArray[np.float64]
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
    robot: Pose2D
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


@dataclass
class _ActiveEvent:
    spec: EventSpec
    index: int  # object index
    time: float  # s: when the move starts (the spec's time, or earlier if triggered)
    start: tuple[float, float, float] | None = None  # x, y, heading when the move began
    done: bool = False


@dataclass
class _Body:
    uid: int
    size: tuple[float, float, float]
    footprint: NDArray[np.float64] = field(repr=False)  # view into the boxes row


def _camera_rotation(pitch_deg: float) -> NDArray[np.float64]:
    """R_base_camera for an OpenCV camera looking along base x, tilted down by pitch."""
    R0 = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
    p = math.radians(pitch_deg)
    Ry = np.array(
        [[math.cos(p), 0.0, math.sin(p)], [0.0, 1.0, 0.0], [-math.sin(p), 0.0, math.cos(p)]]
    )
    R: NDArray[np.float64] = Ry @ R0
    return R


def _yaw_quaternion(heading: float) -> tuple[float, float, float, float]:
    return (0.0, 0.0, math.sin(heading / 2.0), math.cos(heading / 2.0))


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
        self._rng_odom = np.random.default_rng(seeds[1])
        self._rng_reading = np.random.default_rng(seeds[2])
        self._reading_error = (0.0, 0.0, 0.0)

        self._client = pb.connect(pb.DIRECT)
        if self._client < 0:
            raise SimulatorError("pybullet: could not open a DIRECT client")
        self.renderer_used: Literal["tiny", "egl"] = "tiny"
        self._egl_plugin = -1
        if settings.renderer == "egl":
            self._load_egl()

        self._time = 0.0
        x0, y0, th0 = scenario.robot.start
        self._pose = Pose2D(x0, y0, wrap_angle(th0))
        self._odom = self._pose
        self._radius = scenario.robot.radius
        self._collisions = 0
        self._in_collision = False
        self._ended: str | None = None
        self._pending: list[SimEventRecord] = []

        self._boxes = np.zeros((len(scenario.objects), 5))  # [cx, cy, heading, sx, sy]
        self._bodies: list[_Body] = []
        self._build_scene()
        self._events = [
            _ActiveEvent(ev, scenario.object_index(ev.object), ev.time)
            for ev in sorted(scenario.events, key=lambda e: e.time)
        ]

        cam = settings.camera
        fx = cam.width / (2.0 * math.tan(math.radians(cam.hfov_deg) / 2.0))
        if self.renderer_used == "tiny":
            # TinyRenderer samples pixel (u, v) on the ray through (u - W/2, v - H/2 + 1)
            # (measured on tilted planes; see tests/simulator), not at pixel centres
            cx, cy = cam.width / 2.0, cam.height / 2.0 - 1.0
        else:  # OpenGL samples at pixel centres
            cx, cy = (cam.width - 1) / 2.0, (cam.height - 1) / 2.0
        self.intrinsics = CameraIntrinsics(cam.width, cam.height, fx, fx, cx, cy)
        """Pinhole intrinsics of the rendered images (``u = fx X/Z + cx``, OpenCV)."""
        T = np.eye(4)
        T[:3, :3] = _camera_rotation(cam.pitch_deg)
        T[:3, 3] = [cam.mount_x, 0.0, cam.mount_height]
        self.T_base_camera: NDArray[np.float64] = T
        """float64 (4,4): camera pose in the base frame."""
        self._projection = pb.computeProjectionMatrixFOV(
            fov=cam.vfov_deg,
            aspect=cam.width / cam.height,
            nearVal=cam.near,
            farVal=cam.far,
            physicsClientId=self._client,
        )

        self._pending += self._update_objects()
        self._pending += self._update_contact(blocked=False)

    # --- construction -----------------------------------------------------------------

    def _load_egl(self) -> None:
        """Load the EGL renderer plugin (must happen before any body exists)."""
        spec = importlib.util.find_spec("eglRenderer")
        if spec is None or spec.origin is None:
            return
        plugin = pb.loadPlugin(spec.origin, "_eglRendererPlugin", physicsClientId=self._client)
        if plugin >= 0:
            self._egl_plugin = plugin
            self.renderer_used = "egl"

    def _build_scene(self) -> None:
        cid = self._client
        half = (_FLOOR_HALF, _FLOOR_HALF, 0.01)
        floor_vis = pb.createVisualShape(
            pb.GEOM_BOX, halfExtents=half, rgbaColor=[*_FLOOR_COLOR, 1.0], physicsClientId=cid
        )
        self._floor_uid = pb.createMultiBody(
            baseMass=0.0,
            baseVisualShapeIndex=floor_vis,
            basePosition=[0.0, 0.0, -0.01],
            physicsClientId=cid,
        )
        for i, obj in enumerate(self.scenario.objects):
            sx, sy, sz = obj.size
            vis = pb.createVisualShape(
                pb.GEOM_BOX,
                halfExtents=[sx / 2.0, sy / 2.0, sz / 2.0],
                rgbaColor=[*self.scenario.rgb(obj), 1.0],
                physicsClientId=cid,
            )
            uid = pb.createMultiBody(
                baseMass=0.0,
                baseVisualShapeIndex=vis,
                basePosition=[obj.position[0], obj.position[1], sz / 2.0],
                baseOrientation=_yaw_quaternion(obj.heading),
                physicsClientId=cid,
            )
            self._boxes[i] = [obj.position[0], obj.position[1], obj.heading, sx, sy]
            self._bodies.append(_Body(uid, obj.size, self._boxes[i]))
        max_uid = max([self._floor_uid, *(b.uid for b in self._bodies)])
        # segmentation value -> instance id, offset by one so that -1 (nothing) is index 0
        self._seg_lut = np.full(max_uid + 2, -1, dtype=np.int32)
        for i, body in enumerate(self._bodies):
            self._seg_lut[body.uid + 1] = i

    # --- public API -------------------------------------------------------------------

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
        lim = self.settings.limits
        vx = min(max(cmd[0], -lim.vx_max), lim.vx_max)
        vy = min(max(cmd[1], -lim.vy_max), lim.vy_max)
        omega = min(max(cmd[2], -lim.omega_max), lim.omega_max)

        records, self._pending = self._pending, []
        self._time += dt
        records += self._update_objects()
        old = self._pose
        blocked = self._move(vx * dt, vy * dt)
        self._pose = Pose2D(self._pose.x, self._pose.y, wrap_angle(old.theta + omega * dt))
        self._integrate_odometry(old, self._pose, dt)
        o = self.settings.odometry
        if o.reading_sigma_xy > 0.0 or o.reading_sigma_theta > 0.0:
            e = self._rng_reading.standard_normal(3)
            self._reading_error = (
                o.reading_sigma_xy * float(e[0]),
                o.reading_sigma_xy * float(e[1]),
                o.reading_sigma_theta * float(e[2]),
            )
        records += self._update_contact(blocked)
        records += self._check_end()
        return records

    def render(self) -> RenderedFrame:
        """Render RGB, noisy depth and the instance mask from the robot's camera now."""
        cam = self.settings.camera
        W, H = cam.width, cam.height
        T_wc = self._pose.matrix() @ self.T_base_camera
        eye = T_wc[:3, 3]
        target = eye + T_wc[:3, 2]
        up = -T_wc[:3, 1]
        view = pb.computeViewMatrix(
            eye.tolist(), target.tolist(), up.tolist(), physicsClientId=self._client
        )
        renderer = (
            pb.ER_BULLET_HARDWARE_OPENGL if self.renderer_used == "egl" else pb.ER_TINY_RENDERER
        )
        _, _, rgba, zbuf, seg = pb.getCameraImage(
            W,
            H,
            viewMatrix=view,
            projectionMatrix=self._projection,
            renderer=renderer,
            shadow=0,
            physicsClientId=self._client,
        )
        rgb = np.ascontiguousarray(np.asarray(rgba, dtype=np.uint8).reshape(H, W, 4)[:, :, :3])
        b = np.asarray(zbuf, dtype=np.float32).reshape(H, W)
        seg_a = np.asarray(seg, dtype=np.int32).reshape(H, W)  # body unique id, -1 = none

        # OpenGL depth buffer b in [0, 1] -> distance along the optical axis:
        # z_ndc = 2b - 1, z = 2 n f / (f + n - z_ndc (f - n)) = n f / (f - (f - n) b)
        n, f = cam.near, cam.far
        depth = np.float32(n * f) / (np.float32(f) - np.float32(f - n) * b)
        noise = self._rng_depth.standard_normal((H, W), dtype=np.float32)  # drawn every frame
        if self.settings.depth_noise_sigma > 0.0:
            depth += np.float32(self.settings.depth_noise_sigma) * noise
            np.maximum(depth, 0.0, out=depth)
        depth[(b >= 1.0) | (seg_a < 0)] = 0.0  # no return

        instance = self._seg_lut[seg_a + 1]
        counts = np.bincount(instance.ravel() + 1, minlength=len(self._bodies) + 1)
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
            intrinsics=self.intrinsics,
            T_base_camera=self.T_base_camera.copy(),
            T_world_camera=T_wc,
        )

    def truth(self) -> TruthState:
        """Ground truth now: robot pose, objects, collisions and clearance."""
        clearance, nearest = disk_clearance(self._pose.x, self._pose.y, self._radius, self._boxes)
        objects = []
        for i, (obj, body) in enumerate(zip(self.scenario.objects, self._bodies, strict=True)):
            cx, cy, heading = (float(v) for v in body.footprint[:3])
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
        """Start scripted event ``index`` (default: the next not yet started) at the next
        step instead of at its scripted time; returns the index.

        Raises:
            SimulatorError: no such event, or it has already started.
        """
        pending = [i for i, ev in enumerate(self._events) if ev.start is None]
        if index is None:
            if not pending:
                raise SimulatorError("event: every scripted event has already started")
            index = min(pending, key=lambda i: self._events[i].time)
        if not 0 <= index < len(self._events):
            raise SimulatorError(f"event: no event {index} (scenario has {len(self._events)})")
        if index not in pending:
            raise SimulatorError(f"event: event {index} has already started")
        self._events[index].time = self._time
        return index

    def odometry(self) -> Pose2D:
        """Noisy dead-reckoning pose of the base (world frame; equals truth at t = 0), with
        this step's reading error (``odometry.reading_sigma_*``, not integrated).
        """
        ex, ey, et = self._reading_error
        if ex == ey == et == 0.0:
            return self._odom
        return Pose2D(self._odom.x + ex, self._odom.y + ey, wrap_angle(self._odom.theta + et))

    def clearance_at(self, x: float, y: float) -> float:
        """Clearance (m) the robot disk would have at (x, y) with the objects as they are now."""
        return disk_clearance(x, y, self._radius, self._boxes)[0]

    def close(self) -> None:
        """Release the PyBullet client; the world is unusable afterwards."""
        if self._client >= 0:
            if self._egl_plugin >= 0:
                pb.unloadPlugin(self._egl_plugin, physicsClientId=self._client)
            pb.disconnect(physicsClientId=self._client)
            self._client = -1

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

    def _move(self, dx: float, dy: float) -> bool:
        """Translate the robot by (dx, dy), stopping at contact; True if it was blocked."""
        x0, y0 = self._pose.x, self._pose.y
        c0 = self.clearance_at(x0, y0)
        length = math.hypot(dx, dy)
        if length == 0.0:
            return False
        # sub-steps no longer than a quarter radius so that no thin wall can be skipped
        n = max(1, math.ceil(length / (0.25 * self._radius)))
        prev_s = 0.0
        prev_c = c0
        for k in range(1, n + 1):
            s = k / n
            c = self.clearance_at(x0 + s * dx, y0 + s * dy)
            if c < 0.0 and c < prev_c:
                if prev_c >= 0.0:
                    lo, hi = prev_s, s  # lo: no overlap, hi: overlap
                    for _ in range(_BISECT_ITERS):
                        mid = 0.5 * (lo + hi)
                        if self.clearance_at(x0 + mid * dx, y0 + mid * dy) >= 0.0:
                            lo = mid
                        else:
                            hi = mid
                    prev_s = lo
                self._pose = Pose2D(x0 + prev_s * dx, y0 + prev_s * dy, self._pose.theta)
                return True
            prev_s, prev_c = s, c
        self._pose = Pose2D(x0 + dx, y0 + dy, self._pose.theta)
        return False

    def _update_objects(self) -> list[SimEventRecord]:
        """Apply the scripted moves at the current time (kinematic, linear interpolation)."""
        records: list[SimEventRecord] = []
        t = self._time
        for ev in self._events:
            spec = ev.spec
            if ev.done or t < ev.time - _T_EPS:
                continue
            row = self._boxes[ev.index]
            name = self.scenario.objects[ev.index].name
            if ev.start is None:
                ev.start = (float(row[0]), float(row[1]), float(row[2]))
                records.append(
                    SimEventRecord(
                        t,
                        "object_move_started",
                        name,
                        self._object_position(ev.index),
                        f"moving to {list(spec.move_to)} over {spec.duration} s",
                    )
                )
            x0, y0, h0 = ev.start
            h1 = h0 if spec.heading is None else spec.heading
            if t >= ev.time + spec.duration - _T_EPS:
                progress = 1.0
                ev.done = True
            else:
                progress = (t - ev.time) / spec.duration
            row[0] = x0 + progress * (spec.move_to[0] - x0)
            row[1] = y0 + progress * (spec.move_to[1] - y0)
            row[2] = h1 if ev.done else h0 + progress * wrap_angle(h1 - h0)
            body = self._bodies[ev.index]
            pb.resetBasePositionAndOrientation(
                body.uid,
                [float(row[0]), float(row[1]), body.size[2] / 2.0],
                _yaw_quaternion(float(row[2])),
                physicsClientId=self._client,
            )
            if ev.done:
                records.append(
                    SimEventRecord(t, "object_moved", name, self._object_position(ev.index), "")
                )
        return records

    def _object_position(self, index: int) -> tuple[float, float, float]:
        row = self._boxes[index]
        return (float(row[0]), float(row[1]), self._bodies[index].size[2] / 2.0)

    def _update_contact(self, blocked: bool) -> list[SimEventRecord]:
        """Update the contact state; a rising edge counts a collision."""
        clearance, nearest = disk_clearance(self._pose.x, self._pose.y, self._radius, self._boxes)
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

    def _integrate_odometry(self, old: Pose2D, new: Pose2D, dt: float) -> None:
        """Dead reckoning: corrupt the true base-frame displacement and integrate it."""
        o = self.settings.odometry
        c, s = math.cos(old.theta), math.sin(old.theta)
        ddx, ddy = new.x - old.x, new.y - old.y
        d = np.array([c * ddx + s * ddy, -s * ddx + c * ddy, wrap_angle(new.theta - old.theta)])
        draws = self._rng_odom.standard_normal(6)  # always drawn: keeps the stream aligned
        if not d.any():
            return
        mult = np.array([o.trans_mult_sigma, o.trans_mult_sigma, o.rot_mult_sigma])
        add = np.array([o.trans_add_sigma, o.trans_add_sigma, o.rot_add_sigma]) * math.sqrt(dt)
        d_noisy = d * (1.0 + mult * draws[:3]) + add * draws[3:]
        co, so = math.cos(self._odom.theta), math.sin(self._odom.theta)
        self._odom = Pose2D(
            self._odom.x + co * float(d_noisy[0]) - so * float(d_noisy[1]),
            self._odom.y + so * float(d_noisy[0]) + co * float(d_noisy[1]),
            wrap_angle(self._odom.theta + float(d_noisy[2])),
        )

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
        elif self._time >= self.settings.max_time - _T_EPS:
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
