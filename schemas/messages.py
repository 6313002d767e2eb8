"""Every message of the semnav wire contract, as pydantic models.

This module *is* the contract (see ``docs/wire.md`` for the prose version). Units are SI,
poses and points are in the world frame (x forward along the scene, y left, z up, metres;
theta in radians, counter-clockwise from +x) unless a field says otherwise. Camera frames
follow the OpenCV pinhole convention (x right, y down, z forward).

Each model validates once, when built or decoded: strict types (no bool for int, no
string for float), no NaN/inf in scalar floats, exact array dtypes and shapes, and no
unknown fields. Header fields have defaults so that a service can build a message and
let its publisher stamp ``seq``, ``wall_time`` and ``source``.
"""

from __future__ import annotations

from typing import Annotated, ClassVar, Literal, Self

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, JsonValue, model_validator

from schemas.arrays import ArraySpec

Vec2 = Annotated[list[float], Field(min_length=2, max_length=2)]
Vec3 = Annotated[list[float], Field(min_length=3, max_length=3)]
Stationarity = Literal[0, 1]
"""1 = likely-static (walls, flat-base drawers), 0 = likely-dynamic (wheeled drawers...)."""

Image3u8 = Annotated[np.ndarray, ArraySpec("|u1", 3, (None, None, 3))]
Imagef32 = Annotated[np.ndarray, ArraySpec("<f4", 2, min_value=0.0)]
Imagei32 = Annotated[np.ndarray, ArraySpec("<i4", 2, min_value=-1)]
Transform = Annotated[np.ndarray, ArraySpec("<f8", 2, (4, 4))]
Points3f32 = Annotated[np.ndarray, ArraySpec("<f4", 2, (None, 3))]
Volumef32 = Annotated[np.ndarray, ArraySpec("<f4", 3)]
Gridf32 = Annotated[np.ndarray, ArraySpec("<f4", 2)]
Gridi32 = Annotated[np.ndarray, ArraySpec("<i4", 2, min_value=-1)]
States = Annotated[np.ndarray, ArraySpec("<f8", 2, (None, 3))]
Vectorf64 = Annotated[np.ndarray, ArraySpec("<f8", 1)]


class _Model(BaseModel):
    model_config = ConfigDict(
        strict=True,
        extra="forbid",
        allow_inf_nan=False,
        arbitrary_types_allowed=True,
        populate_by_name=True,
        frozen=False,
    )


def _same_shape(model: BaseModel, name: str, reference: str) -> None:
    """Refuse ``model`` when array field ``name`` has another shape than ``reference``."""
    array, ref = getattr(model, name), getattr(model, reference)
    if array.shape != ref.shape:
        raise ValueError(f"{name}: shape {array.shape} differs from {reference} {ref.shape}")


class Pose(_Model):
    """Planar pose of the robot base in the world frame."""

    x: float = Field(description="m")
    y: float = Field(description="m")
    theta: float = Field(description="rad, counter-clockwise from +x")


class Message(_Model):
    """Common header of every message."""

    SCHEMA: ClassVar[str] = ""

    schema_: str = Field(
        "", alias="schema", description='"<Name>/<version>", e.g. "CbfGrid/2" (filled in)'
    )
    seq: int = Field(0, ge=0, description="per-publisher counter, starts at 0")
    stamp: float = Field(0.0, description="simulation time, s")
    frame_seq: int = Field(-1, ge=-1, description="seq of the sensor frame this derives from")
    wall_time: float = Field(0.0, ge=0.0, description="Unix time at publication, s")
    source: str = Field("", max_length=64, description="publishing service")

    @model_validator(mode="after")
    def _check_schema(self) -> Self:
        if not self.schema_:
            self.schema_ = self.SCHEMA
        elif self.schema_ != self.SCHEMA:
            raise ValueError(f"schema: {self.schema_!r}, expected {self.SCHEMA!r}")
        return self


# --- simulator -------------------------------------------------------------------------


class CameraInfo(_Model):
    """Pinhole intrinsics (pixels) and the camera's mount on the robot base."""

    width: int = Field(gt=0, le=4096, description="image width, px")
    height: int = Field(gt=0, le=4096, description="image height, px")
    fx: float = Field(gt=0.0, description="focal length x, px")
    fy: float = Field(gt=0.0, description="focal length y, px")
    cx: float = Field(description="principal point x, px")
    cy: float = Field(description="principal point y, px")
    T_base_camera: Transform = Field(description="float64 (4,4): camera pose in the base frame")


class InstanceInfo(_Model):
    """One object instance visible in a frame's instance mask."""

    instance_id: int = Field(ge=0)
    class_name: str = Field(min_length=1, max_length=64)


class Frame(Message):
    """One RGB-D frame with ground-truth instance masks and odometry."""

    SCHEMA: ClassVar[str] = "Frame/1"

    rgb: Image3u8 = Field(description="uint8 (H,W,3)")
    depth: Imagef32 = Field(
        description="float32 (H,W), metres along the optical axis, 0 = no return"
    )
    instance: Imagei32 = Field(description="int32 (H,W), instance id, -1 where no object")
    instances: list[InstanceInfo] = Field(description="the instances of this frame's mask")
    camera: CameraInfo
    odometry: Pose = Field(description="noisy dead-reckoning pose of the base")

    @model_validator(mode="after")
    def _shapes(self) -> Self:
        hw = (self.camera.height, self.camera.width)
        for name in ("rgb", "depth", "instance"):
            if getattr(self, name).shape[:2] != hw:
                raise ValueError(f"{name}: shape {getattr(self, name).shape[:2]}, camera says {hw}")
        return self


class TruthObject(_Model):
    """Ground truth of one scene object (an oriented box)."""

    instance_id: int = Field(ge=0)
    name: str = Field(min_length=1, max_length=64)
    class_name: str = Field(min_length=1, max_length=64)
    position: Vec3 = Field(description="box centre [x,y,z], m")
    heading: float = Field(description="yaw, rad")
    size: Vec3 = Field(description="[sx,sy,sz], m, in the box's own frame")


class GroundTruth(Message):
    """The simulator's truth, for evaluation only (no service may steer on it)."""

    SCHEMA: ClassVar[str] = "GroundTruth/1"

    robot: Pose
    objects: list[TruthObject]
    collisions: int = Field(ge=0, description="collisions so far (rising edges of contact)")
    in_collision: bool
    clearance: float = Field(description="robot surface to nearest object surface, m")


class SimEvent(Message):
    """Something that happened in the simulation."""

    SCHEMA: ClassVar[str] = "SimEvent/1"

    kind: Literal["object_move_started", "object_moved", "collision", "scenario_end"]
    object_name: str | None = Field(None, description="object concerned, if any")
    position: Vec3 | None = Field(None, description="object or robot position, m")
    reason: str = Field("", max_length=256, description='e.g. "goal_reached", "timeout"')


# --- perception ------------------------------------------------------------------------


class PoseEstimate(Message):
    """The localised pose of the robot base (world frame)."""

    SCHEMA: ClassVar[str] = "PoseEstimate/1"

    x: float = Field(description="m")
    y: float = Field(description="m")
    theta: float = Field(description="rad")
    localisation: Literal["registered", "odometry"] = Field(
        "odometry", description="registered against static structure, or odometry fallback"
    )


class ObservationCamera(CameraInfo):
    """Camera of an observation, with its pose in the world as estimated."""

    T_world_camera: Transform = Field(description="float64 (4,4): camera pose in the world")


class Segment(_Model):
    """One object instance segmented from a frame."""

    instance_id: int = Field(ge=0)
    class_name: str = Field(min_length=1, max_length=64)
    stationarity: Stationarity
    points: Points3f32 = Field(description="float32 (N,3), world frame, m")
    centroid: Vec3 = Field(description="[x,y,z], world frame, m")


class Observations(Message):
    """Semantic point-cloud observations of one frame."""

    SCHEMA: ClassVar[str] = "Observations/1"

    pose: Pose
    camera: ObservationCamera
    depth: Imagef32 = Field(description="float32 (H,W), m, 0 = no return or ignored")
    instance: Imagei32 = Field(description="int32 (H,W), segment instance id, -1 = none")
    segments: list[Segment]

    @model_validator(mode="after")
    def _shapes(self) -> Self:
        hw = (self.camera.height, self.camera.width)
        for name in ("depth", "instance"):
            if getattr(self, name).shape != hw:
                raise ValueError(f"{name}: shape {getattr(self, name).shape}, camera says {hw}")
        return self


# --- mapper ----------------------------------------------------------------------------


class GaussBetaState(_Model):
    """POCD's Gaussian-Beta state over geometric change l and consistency v."""

    mu: float = Field(description="mean of l, m")
    sigma: float = Field(ge=0.0, description="std of l, m")
    alpha: float = Field(gt=0.0)
    beta: float = Field(gt=0.0)


class Tsdf(_Model):
    """A world-frame TSDF voxel grid."""

    origin: Vec3 = Field(description="centre of voxel [0,0,0], world frame, m")
    voxel_size: float = Field(gt=0.0, description="m")
    distance: Volumef32 = Field(description="float32 (nx,ny,nz) [ix,iy,iz], m, positive outside")
    weight: Volumef32 = Field(description="float32 (nx,ny,nz), 0 = unobserved")

    @model_validator(mode="after")
    def _shapes(self) -> Self:
        _same_shape(self, "weight", "distance")
        return self


class _ObjectFields(_Model):
    """What every mapped object carries in every library, whatever its TSDF."""

    id: int = Field(ge=0, description="stable while the object lives")
    class_name: str = Field(min_length=1, max_length=64)
    stationarity: Stationarity
    position: Vec3 = Field(description="[x,y,z], world frame, m")
    heading: float = Field(description="yaw, rad")
    consistency: float = Field(ge=0.0, le=1.0, description="E[v]")
    state: GaussBetaState
    n_observations: int = Field(ge=0)
    last_seen: float = Field(description="sim time of the last association, s")


class MappedObject(_ObjectFields):
    """One object of a full library (ObjectLibrary/1), with its TSDF."""

    tsdf: Tsdf


class LibraryObject(_ObjectFields):
    """One object of an ObjectLibrary/2: its TSDF only when it changed.

    ``tsdf_version`` names the object's TSDF within the library's ``stream``: the mapper
    takes it from one counter for the whole map whenever an object's TSDF changes, so
    ``(id, tsdf_version)`` never names two different TSDFs in one stream. ``tsdf`` is
    that TSDF, or None when the receiver already has it (the object's TSDF did not
    change since the version was first sent).
    """

    tsdf_version: int = Field(ge=0, description="version of the TSDF within the stream")
    tsdf: Tsdf | None = Field(
        None, description="the TSDF of that version, None: unchanged (already sent)"
    )


class ObjectLibrary(Message):
    """The object-level map, every object with its TSDF (the full library).

    The header is that of the observation the library answers (one library per
    observation, integrated or rejected); ``map_stamp`` is how old its content is. The
    mapper sends it as ObjectLibrary/2 (:class:`ObjectLibraryDelta`); this is what
    :class:`schemas.library.LibraryAssembler` rebuilds from that stream, with the
    header of the ObjectLibrary/2 it answers.
    """

    SCHEMA: ClassVar[str] = "ObjectLibrary/1"

    objects: list[MappedObject]
    map_stamp: float | None = Field(
        None,
        description="sim time of the newest observation integrated into this map, s (the "
        "snapshot's for a restored map; it stays behind the header's stamp while "
        "observations are rejected); None: not given (a reader takes the header's stamp)",
    )


class ObjectLibraryDelta(Message):
    """ObjectLibrary/2, the mapper's library on the wire: a key library or a delta.

    Every object is listed in every message with its pose, class, consistency and state,
    as in ObjectLibrary/1; its TSDF only when it changed (a *delta*) or in every object
    (a *key* library, ``key`` True). A receiver rebuilds the full library with
    :class:`schemas.library.LibraryAssembler`, which gives the ObjectLibrary/1 the
    message stands for. ``stream`` names the numbering of the TSDF versions: a mapper
    draws a new one whenever it starts, restarts, restores a snapshot or resets, and the
    first library of a stream is a key library; a delta of another stream than the key
    library a receiver holds cannot be rebuilt from it.
    """

    SCHEMA: ClassVar[str] = "ObjectLibrary/2"

    key: bool = Field(description="True: a key library, every object carries its TSDF")
    stream: str = Field(
        min_length=1,
        max_length=64,
        description="the TSDF versions' numbering (new on every mapper start or reset)",
    )
    objects: list[LibraryObject]
    map_stamp: float | None = Field(
        None,
        description="sim time of the newest observation integrated into this map, s "
        "(as in ObjectLibrary/1)",
    )

    @model_validator(mode="after")
    def _key_complete(self) -> Self:
        if self.key:
            for i, o in enumerate(self.objects):
                if o.tsdf is None:
                    raise ValueError(f"objects.{i}.tsdf: a key library carries every TSDF")
        return self


class LibraryRequest(Message):
    """A subscriber asks the mapper for a key library on its next publication.

    Sent by a receiver of ``mapper/objects`` that cannot rebuild the library (it started
    late, lost a message, or the mapper restarted); the header's ``source`` names it.
    """

    SCHEMA: ClassVar[str] = "LibraryRequest/1"

    reason: str = Field(min_length=1, max_length=256, description="why, for the mapper's log")


# --- cbf -------------------------------------------------------------------------------


class CbfParams(_Model):
    """Parameters of the object-aware CBF (docs/math.md section 2)."""

    theta_z: float = Field(description="top of the traversable height band, m")
    theta_zero: float = Field(description="zero-level threshold, m")
    cutoff: float = Field(description="theta_cutoff")
    bias: float = Field(description="b, m")
    lambda_c: float = Field(description="consistency factor")
    lambda_s: float = Field(description="stationarity factor")


class CbfGrid(Message):
    """The CBF h over the floor, and which map data it was built from.

    The header (``stamp``, ``frame_seq``) is that of the newest ObjectLibrary the CBF
    service received, so that the lockstep loop can pair the grid with frame n. The
    content may be older: ``library_seq``, ``library_stamp`` and ``library_frame_seq`` name
    the library it was built from, and ``degraded`` says why it is not built from the
    newest one (None when it is). A consumer measures the map's age from
    ``library_stamp``, never from the header.
    """

    SCHEMA: ClassVar[str] = "CbfGrid/2"

    origin: Vec2 = Field(description="centre of cell [0,0], world frame, m")
    resolution: float = Field(gt=0.0, description="cell size, m")
    h: Gridf32 = Field(description="float32 (ny,nx) [iy,ix]; h[iy,ix] at origin + (ix,iy)*res")
    object_id: Gridi32 = Field(description="int32 (ny,nx), object attaining the min, -1 none")
    mode: Literal["semantic", "geometric"]
    params: CbfParams
    library_seq: int = Field(ge=-1, description="seq of the ObjectLibrary it was built from")
    library_stamp: float = Field(
        description="sim time of the map data it was built from: that ObjectLibrary's "
        "map_stamp, else its stamp, s"
    )
    library_frame_seq: int = Field(
        ge=-1, description="frame_seq of the ObjectLibrary it was built from (-1: a snapshot)"
    )
    library_source: str = Field(
        "", max_length=64, description="source of the ObjectLibrary it was built from"
    )
    degraded: str | None = Field(
        None,
        max_length=500,
        description="None: built from the newest library; else why not (that library was "
        "rejected, or the build failed) and this is the last good grid sent again",
    )

    @model_validator(mode="after")
    def _shapes(self) -> Self:
        _same_shape(self, "object_id", "h")
        return self


# --- controller ------------------------------------------------------------------------

CommandStatus = Literal[
    "ok",
    "slack",
    "fallback",
    "stale_input",
    "stale_map",
    "no_goal",
    "no_map",
    "goal_reached",
    "stuck",
    "recover",
]
"""Why the command is what it is; every status but ok/slack/stuck/recover is a zero command.
``recover``: h < 0 at the pose (inside an unsafe region); the command backs out along
grad h at the controller's ``recovery_speed``, or is zero where grad h gives no way out.
``stale_map``: the map data is older than ``grid_timeout`` or the CBF grid is not built from
the newest library (``CbfGrid.degraded``). ``stuck``: the MPC solved (as ``ok``/``slack``)
but the robot made no progress along its path (or toward the goal without one) for
``stuck_time`` s; the command still moves."""


class Goal(Message):
    """Navigation goal."""

    SCHEMA: ClassVar[str] = "Goal/1"

    x: float = Field(description="m")
    y: float = Field(description="m")
    theta: float | None = Field(None, description="optional final heading, rad")
    tolerance: float = Field(0.2, gt=0.0, description="position tolerance, m")


class VelocityCommand(Message):
    """World-frame velocity command for the omnidirectional base."""

    SCHEMA: ClassVar[str] = "VelocityCommand/1"

    vx: float = Field(description="m/s, world frame")
    vy: float = Field(description="m/s, world frame")
    omega: float = Field(description="rad/s")
    status: CommandStatus
    solve_ms: float = Field(ge=0.0, description="QP build + solve time, ms")
    h: float | None = Field(description="CBF at the current pose (None without a map)")
    pose_seq: int = Field(ge=-1, description="seq of the PoseEstimate used")
    grid_seq: int = Field(ge=-1, description="seq of the CbfGrid used, -1 none")


class Plan(Message):
    """The MPC's predicted trajectory."""

    SCHEMA: ClassVar[str] = "Plan/1"

    states: States = Field(description="float64 (T+1,3) [x,y,theta]")
    inputs: States = Field(description="float64 (T,3) [vx,vy,omega]")
    h: Vectorf64 = Field(description="float64 (T+1,), h along the plan")
    dt: float = Field(gt=0.0, description="s")
    gamma: float = Field(gt=0.0, le=1.0, description="gamma_bar")
    controller: Literal["cbf", "state"]

    @model_validator(mode="after")
    def _shapes(self) -> Self:
        n = self.inputs.shape[0]
        for name in ("states", "h"):
            if getattr(self, name).shape[0] != n + 1:
                raise ValueError(f"{name}: needs {n + 1} rows for {n} inputs")
        return self


# --- planner ---------------------------------------------------------------------------

Waypoints = Annotated[np.ndarray, ArraySpec("<f8", 2, (None, 2))]
PathStatus = Literal["ok", "no_path", "goal_blocked", "no_map", "no_goal"]


class Path(Message):
    """The global planner's path from the robot to the goal, on the CBF grid's cost map.

    One Path per CbfGrid (its ``frame_seq`` is the grid's): either planned on that grid
    or an earlier path checked against it and kept (``planned_stamp`` says when it was
    planned, ``library_seq`` on which library).
    """

    SCHEMA: ClassVar[str] = "Path/1"

    status: PathStatus
    goal: Vec2 | None = Field(description="[x, y] of the goal planned to, m (nil: no goal)")
    waypoints: Waypoints = Field(
        description="float64 (N,2) [x,y] world frame, m; robot position first, goal last; "
        "(0,2) unless status is ok"
    )
    length: float = Field(ge=0.0, description="polyline length, m")
    cost: float = Field(ge=0.0, description="cost of the path on its cost map, m x density")
    library_seq: int = Field(ge=-1, description="seq of the ObjectLibrary planned on")
    planned_stamp: float = Field(description="simulation time the path was planned, s")
    reason: str = Field(
        "", max_length=64, description="why it was (re)planned: first, goal, map, stuck, age, retry"
    )

    @model_validator(mode="after")
    def _waypoints(self) -> Self:
        n = self.waypoints.shape[0]
        if self.status == "ok" and n < 2:
            raise ValueError(f"waypoints: status ok needs >= 2 waypoints, got {n}")
        if self.status != "ok" and n != 0:
            raise ValueError(f"waypoints: status {self.status} carries none, got {n}")
        return self


# --- every service ---------------------------------------------------------------------


STATUS_PERIOD = 1.0
"""s between two ServiceStatus heartbeats of a service."""
STATUS_STALE_AFTER = 3.0
"""s after which a service's newest status is stale (three heartbeats missed): a frozen,
stopped or GIL-starved process, or a lost route; its rate and counters are old news."""


class ServiceStatus(Message):
    """1 Hz heartbeat of a service (every ``STATUS_PERIOD``)."""

    SCHEMA: ClassVar[str] = "ServiceStatus/1"

    service: str = Field(min_length=1, max_length=64)
    state: Literal["starting", "running", "degraded", "stopping"]
    rate_hz: float = Field(ge=0.0, description="main-loop output rate over the last second")
    last_error: str | None = None
    counters: dict[str, int] = Field(default_factory=dict)
    run_id: str | None = Field(
        None,
        max_length=128,
        description="the run the service's state belongs to: the newest Reset/1's run_id "
        "(nil until a reset; an optional field of ServiceStatus/1)",
    )


# --- control from the dashboard and experiments -----------------------------------------


class Reset(Message):
    """Reset a stack to a fresh start: every service drops its state and restarts.

    Each service that receives it stops its node, undeclares what the node declared,
    clears its status counters and starts a fresh node from its start settings (defaults,
    ``--config``, ``--set``) with ``settings[<service>]`` applied on top (dotted keys, as
    ``--set``), e.g. ``{"simulator": {"scenario": "/path/s.toml", "seed": 3}}``. A
    service not named restarts with its start settings. With ``from_defaults`` the
    ``--set`` overrides of the start are dropped: ``settings[<service>]`` are then all of
    them, as a fresh stack started with that table would have. Its status then carries
    ``run_id``. A reset stack behaves exactly as a freshly started one.
    """

    SCHEMA: ClassVar[str] = "Reset/1"

    run_id: str = Field(min_length=1, max_length=128, description="id of the new run")
    settings: dict[str, dict[str, JsonValue]] = Field(
        default_factory=dict, description="service -> dotted setting key -> value"
    )
    from_defaults: bool = Field(
        False,
        description="start from the defaults (and --config), not from the --set overrides "
        "the service was started with: ``settings`` is then the whole of them",
    )


SettingValue = bool | int | float | str


class SettingsUpdate(Message):
    """Live change of a service's settings (dashboard sliders, experiments).

    ``values`` uses the same dotted keys as ``--set`` (e.g. ``{"gamma_bar": 0.03}``).
    The service validates the result against its typed settings and applies all of
    ``values`` or none; a rejected update is counted in its status with the reason.
    """

    SCHEMA: ClassVar[str] = "SettingsUpdate/1"

    service: str = Field(min_length=1, max_length=64, description="target service")
    values: dict[str, SettingValue] = Field(description="dotted setting key -> new value")


class SimControl(Message):
    """Commands to the simulator: pause/resume the clock, trigger a scripted event now."""

    SCHEMA: ClassVar[str] = "SimControl/1"

    action: Literal["pause", "resume", "trigger_event"]
    event: int | None = Field(
        None,
        ge=0,
        description="trigger_event: index into the scenario's [[events]]; "
        "None = the next one not yet started",
    )


MESSAGES: tuple[type[Message], ...] = (
    Frame,
    GroundTruth,
    SimEvent,
    PoseEstimate,
    Observations,
    ObjectLibrary,
    ObjectLibraryDelta,
    LibraryRequest,
    CbfGrid,
    Goal,
    VelocityCommand,
    Plan,
    Path,
    ServiceStatus,
    SettingsUpdate,
    SimControl,
    Reset,
)
"""Every message model; tests walk this so a new one cannot be missed."""

BY_SCHEMA: dict[str, type[Message]] = {m.SCHEMA: m for m in MESSAGES}
