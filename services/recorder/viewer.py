"""Viewer channels: decoded wire messages -> Foxglove's message types (pure functions).

Foxglove and Rerun cannot decode msgpack, so a recording also carries these, derived from
the same messages (topics below ``<ns>/viewer/``; every ``timestamp`` is the header
``stamp``, simulation time, so transforms and images line up in sim time):

==============================  =====================================  ======================
topic                            type                                   from
==============================  =====================================  ======================
``camera/rgb``                   RawImage ``rgb8``, frame ``camera``    Frame/1
``camera/depth``                 RawImage ``32FC1`` (m, 0 = no return)  Frame/1
``camera/calibration``           CameraCalibration (pinhole, no dist.)  Frame/1
``tf``                           FrameTransform ``base -> camera``      Frame/1
``tf``                           FrameTransform ``world -> base``       GroundTruth/1
``tf``                           FrameTransform ``world -> base_est``   PoseEstimate/1
``poses/true``                   PosesInFrame (path so far, ``world``)  GroundTruth/1
``poses/estimated``              PosesInFrame                           PoseEstimate/1
``truth/objects``                SceneUpdate, grey boxes with names     GroundTruth/1
``objects``                      SceneUpdate, boxes coloured by E[v]    ObjectLibrary/1
``cbf/grid``                     Grid, fields ``h`` (f32), ``object``   CbfGrid/1
``plan``                         SceneUpdate, line strip of the plan    Plan/1
``path``                         SceneUpdate, line strip                a path message
==============================  =====================================  ======================

Frames: ``world`` (z up), ``base`` (true robot base), ``base_est`` (estimated base),
``camera`` (OpenCV optical frame, child of ``base``). An object's box is its TSDF's
near-surface voxels (``|distance| <= voxel_size``, observed) bounded in the object's own
frame (its position and heading); E[v] colours it from red (0.4, the pruning threshold)
to green (1.0).
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from foxglove.messages import (
    CameraCalibration,
    Color,
    CubePrimitive,
    FrameTransform,
    Grid,
    KeyValuePair,
    LinePrimitive,
    LinePrimitiveLineType,
    PackedElementField,
    PackedElementFieldNumericType,
    Point3,
    Pose,
    PosesInFrame,
    Quaternion,
    RawImage,
    SceneEntity,
    SceneEntityDeletion,
    SceneEntityDeletionType,
    SceneUpdate,
    TextPrimitive,
    Timestamp,
    Vector2,
    Vector3,
)

from schemas.messages import (
    CbfGrid,
    Frame,
    GroundTruth,
    MappedObject,
    Message,
    ObjectLibrary,
    Plan,
    PoseEstimate,
)

WORLD, BASE, BASE_EST, CAMERA = "world", "base", "base_est", "camera"
PRUNE_EV = 0.4
HISTORY = 2000
"""Poses kept in a PosesInFrame path (the newest)."""

View = tuple[str, Any]
"""(topic below ``<ns>/viewer/``, a foxglove message)."""


def stamp(t: float) -> Timestamp:
    """A Foxglove Timestamp of ``t`` seconds (>= 0)."""
    t = max(float(t), 0.0)
    sec = math.floor(t)
    return Timestamp(sec, min(round((t - sec) * 1e9), 999_999_999))


def yaw_quaternion(theta: float) -> Quaternion:
    return Quaternion(x=0.0, y=0.0, z=math.sin(theta / 2), w=math.cos(theta / 2))


def matrix_quaternion(r: np.ndarray) -> Quaternion:
    """Quaternion of a 3x3 rotation matrix."""
    x, y, z, w = quaternion_xyzw(r)
    return Quaternion(x=x, y=y, z=z, w=w)


def quaternion_xyzw(r: np.ndarray) -> tuple[float, float, float, float]:
    """(x, y, z, w) of a 3x3 rotation matrix (Shepperd's method, w >= 0)."""
    m = np.asarray(r, dtype=np.float64)
    tr = float(m[0, 0] + m[1, 1] + m[2, 2])
    if tr > 0.0:
        s = math.sqrt(tr + 1.0) * 2
        w, x = 0.25 * s, (m[2, 1] - m[1, 2]) / s
        y, z = (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = math.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2]) * 2
        w, x = (m[2, 1] - m[1, 2]) / s, 0.25 * s
        y, z = (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s
    elif m[1, 1] > m[2, 2]:
        s = math.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2]) * 2
        w, x = (m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s
        y, z = 0.25 * s, (m[1, 2] + m[2, 1]) / s
    else:
        s = math.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1]) * 2
        w, x = (m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s
        y, z = (m[1, 2] + m[2, 1]) / s, 0.25 * s
    if w < 0:
        w, x, y, z = -w, -x, -y, -z
    return float(x), float(y), float(z), float(w)


def planar_pose(x: float, y: float, theta: float, z: float = 0.0) -> Pose:
    return Pose(position=Vector3(x=x, y=y, z=z), orientation=yaw_quaternion(theta))


def consistency_rgb(ev: float) -> tuple[float, float, float]:
    """Red at E[v] <= 0.4 (pruning) through yellow (0.7) to green at 1.0."""
    u = min(max((ev - PRUNE_EV) / (1.0 - PRUNE_EV), 0.0), 1.0)
    return min(1.0, 2.0 * (1.0 - u)), min(1.0, 2.0 * u), 0.1


def consistency_color(ev: float, alpha: float = 0.6) -> Color:
    r, g, b = consistency_rgb(ev)
    return Color(r=r, g=g, b=b, a=alpha)


# --- sensor -----------------------------------------------------------------------------


def frame_views(f: Frame) -> list[View]:
    """RGB and depth images, the calibration and the camera mount of one frame."""
    cam, ts = f.camera, stamp(f.stamp)
    w, h = cam.width, cam.height
    rgb = RawImage(
        timestamp=ts,
        frame_id=CAMERA,
        width=w,
        height=h,
        encoding="rgb8",
        step=3 * w,
        data=np.ascontiguousarray(f.rgb).tobytes(),
    )
    depth = RawImage(
        timestamp=ts,
        frame_id=CAMERA,
        width=w,
        height=h,
        encoding="32FC1",
        step=4 * w,
        data=np.ascontiguousarray(f.depth, dtype="<f4").tobytes(),
    )
    k = [cam.fx, 0.0, cam.cx, 0.0, cam.fy, cam.cy, 0.0, 0.0, 1.0]
    p = [cam.fx, 0.0, cam.cx, 0.0, 0.0, cam.fy, cam.cy, 0.0, 0.0, 0.0, 1.0, 0.0]
    calib = CameraCalibration(
        timestamp=ts,
        frame_id=CAMERA,
        width=w,
        height=h,
        distortion_model="plumb_bob",
        D=[0.0] * 5,
        K=k,
        R=[1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
        P=p,
    )
    t = cam.T_base_camera
    mount = FrameTransform(
        timestamp=ts,
        parent_frame_id=BASE,
        child_frame_id=CAMERA,
        translation=Vector3(x=float(t[0, 3]), y=float(t[1, 3]), z=float(t[2, 3])),
        rotation=matrix_quaternion(t[:3, :3]),
    )
    return [
        ("camera/rgb", rgb),
        ("camera/depth", depth),
        ("camera/calibration", calib),
        ("tf", mount),
    ]


# --- poses ------------------------------------------------------------------------------


@dataclass
class PathHistory:
    """The newest ``maxlen`` planar poses of one trajectory."""

    maxlen: int = HISTORY
    poses: deque[tuple[float, float, float]] = field(default_factory=deque)

    def add(self, x: float, y: float, theta: float) -> None:
        self.poses.append((x, y, theta))
        while len(self.poses) > self.maxlen:
            self.poses.popleft()


def pose_views(
    t: float, x: float, y: float, theta: float, child: str, topic: str, history: PathHistory
) -> list[View]:
    """The transform ``world -> child`` and the path so far (``history`` gets the pose)."""
    history.add(x, y, theta)
    ts = stamp(t)
    tf = FrameTransform(
        timestamp=ts,
        parent_frame_id=WORLD,
        child_frame_id=child,
        translation=Vector3(x=x, y=y, z=0.0),
        rotation=yaw_quaternion(theta),
    )
    path = PosesInFrame(
        timestamp=ts,
        frame_id=WORLD,
        poses=[planar_pose(px, py, pt) for px, py, pt in history.poses],
    )
    return [("tf", tf), (topic, path)]


def truth_views(g: GroundTruth, history: PathHistory) -> list[View]:
    """The true pose and path, and the true object boxes (grey, named)."""
    out = pose_views(g.stamp, g.robot.x, g.robot.y, g.robot.theta, BASE, "poses/true", history)
    ts = stamp(g.stamp)
    entities = []
    for o in g.objects:
        pose = planar_pose(o.position[0], o.position[1], o.heading, o.position[2])
        label = Pose(
            position=Vector3(
                x=o.position[0], y=o.position[1], z=o.position[2] + o.size[2] / 2 + 0.15
            ),
            orientation=yaw_quaternion(0.0),
        )
        entities.append(
            SceneEntity(
                timestamp=ts,
                frame_id=WORLD,
                id=f"truth/{o.name}",
                cubes=[
                    CubePrimitive(
                        pose=pose,
                        size=Vector3(x=o.size[0], y=o.size[1], z=o.size[2]),
                        color=Color(r=0.6, g=0.6, b=0.6, a=0.25),
                    )
                ],
                texts=[
                    TextPrimitive(
                        pose=label,
                        billboard=True,
                        font_size=14.0,
                        scale_invariant=True,
                        color=Color(r=0.8, g=0.8, b=0.8, a=1),
                        text=f"{o.name} ({o.class_name})",
                    )
                ],
                metadata=[KeyValuePair(key="class", value=o.class_name)],
            )
        )
    out.append(
        (
            "truth/objects",
            SceneUpdate(
                deletions=[SceneEntityDeletion(timestamp=ts, type=SceneEntityDeletionType.All)],
                entities=entities,
            ),
        )
    )
    return out


def estimate_views(p: PoseEstimate, history: PathHistory) -> list[View]:
    return pose_views(p.stamp, p.x, p.y, p.theta, BASE_EST, "poses/estimated", history)


# --- map --------------------------------------------------------------------------------


def object_box(o: MappedObject) -> tuple[np.ndarray, np.ndarray] | None:
    """Centre (3,) in the world and size (3,) in the object's frame of the object's
    near-surface observed voxels, or None if it has none.
    """
    t = o.tsdf
    near = (np.abs(t.distance) <= t.voxel_size) & (t.weight > 0)
    idx = np.argwhere(near)
    if idx.size == 0:
        return None
    pts = np.asarray(t.origin) + idx * t.voxel_size  # voxel centres, world
    c, s = math.cos(o.heading), math.sin(o.heading)
    rel = pts - np.asarray(o.position)
    local = np.stack(
        [c * rel[:, 0] + s * rel[:, 1], -s * rel[:, 0] + c * rel[:, 1], rel[:, 2]], axis=1
    )
    lo = local.min(axis=0) - t.voxel_size / 2
    hi = local.max(axis=0) + t.voxel_size / 2
    mid = (lo + hi) / 2
    centre = np.asarray(o.position) + np.array(
        [c * mid[0] - s * mid[1], s * mid[0] + c * mid[1], mid[2]]
    )
    return centre, hi - lo


def library_views(lib: ObjectLibrary) -> list[View]:
    """Every mapped object as a box coloured by E[v] with a label (id, class, E[v],
    static/dynamic); the update replaces all earlier objects.
    """
    ts = stamp(lib.stamp)
    entities = []
    for o in lib.objects:
        box = object_box(o)
        if box is None:
            continue
        centre, size = box
        kind = "static" if o.stationarity == 1 else "dynamic"
        pose = planar_pose(float(centre[0]), float(centre[1]), o.heading, float(centre[2]))
        label = Pose(
            position=Vector3(
                x=float(centre[0]), y=float(centre[1]), z=float(centre[2] + size[2] / 2 + 0.3)
            ),
            orientation=yaw_quaternion(0.0),
        )
        entities.append(
            SceneEntity(
                timestamp=ts,
                frame_id=WORLD,
                id=f"object/{o.id}",
                cubes=[
                    CubePrimitive(
                        pose=pose,
                        size=Vector3(x=float(size[0]), y=float(size[1]), z=float(size[2])),
                        color=consistency_color(o.consistency),
                    )
                ],
                texts=[
                    TextPrimitive(
                        pose=label,
                        billboard=True,
                        font_size=16.0,
                        scale_invariant=True,
                        color=Color(r=1, g=1, b=1, a=1),
                        text=f"#{o.id} {o.class_name} ({kind}) E[v]={o.consistency:.2f}",
                    )
                ],
                metadata=[
                    KeyValuePair(key="consistency", value=f"{o.consistency:.4f}"),
                    KeyValuePair(key="class", value=o.class_name),
                    KeyValuePair(key="stationarity", value=str(o.stationarity)),
                    KeyValuePair(key="n_observations", value=str(o.n_observations)),
                ],
            )
        )
    return [
        (
            "objects",
            SceneUpdate(
                deletions=[SceneEntityDeletion(timestamp=ts, type=SceneEntityDeletionType.All)],
                entities=entities,
            ),
        )
    ]


def grid_views(g: CbfGrid) -> list[View]:
    """The CBF as a Grid on the floor: per cell ``h`` (float32, m-like) and ``object``
    (int32, -1 none); row iy, column ix, the grid's corner half a cell before the centre
    of cell [0,0].
    """
    ny, nx = g.h.shape
    cells = np.empty((ny, nx), dtype=[("h", "<f4"), ("object", "<i4")])
    cells["h"], cells["object"] = g.h, g.object_id
    res = g.resolution
    corner = Pose(
        position=Vector3(x=g.origin[0] - res / 2, y=g.origin[1] - res / 2, z=0.0),
        orientation=Quaternion(x=0.0, y=0.0, z=0.0, w=1.0),
    )
    grid = Grid(
        timestamp=stamp(g.stamp),
        frame_id=WORLD,
        pose=corner,
        column_count=nx,
        cell_size=Vector2(x=res, y=res),
        row_stride=8 * nx,
        cell_stride=8,
        fields=[
            PackedElementField(name="h", offset=0, type=PackedElementFieldNumericType.Float32),
            PackedElementField(name="object", offset=4, type=PackedElementFieldNumericType.Int32),
        ],
        data=cells.tobytes(),
    )
    return [("cbf/grid", grid)]


def line_update(
    ts: Timestamp,
    entity: str,
    points: Sequence[tuple[float, float, float]],
    color: Color,
    thickness: float = 0.04,
) -> SceneUpdate:
    line = LinePrimitive(
        type=LinePrimitiveLineType.LineStrip,
        pose=Pose(
            position=Vector3(x=0.0, y=0.0, z=0.0),
            orientation=Quaternion(x=0.0, y=0.0, z=0.0, w=1.0),
        ),
        thickness=thickness,
        scale_invariant=False,
        points=[Point3(x=x, y=y, z=z) for x, y, z in points],
        color=color,
    )
    return SceneUpdate(
        entities=[SceneEntity(timestamp=ts, frame_id=WORLD, id=entity, lines=[line])]
    )


def plan_views(p: Plan) -> list[View]:
    """The MPC's predicted states as a green line 5 cm above the floor."""
    pts = [(float(x), float(y), 0.05) for x, y in np.asarray(p.states)[:, :2]]
    return [("plan", line_update(stamp(p.stamp), "plan", pts, Color(r=0.1, g=0.9, b=0.2, a=1.0)))]


def path_points(msg: Message) -> np.ndarray | None:
    """The (N,2+) float array of a path message: its first 2-D float field with 2 or 3
    columns (x, y[, theta or z]); None if it has none.
    """
    for name in type(msg).model_fields:
        v = getattr(msg, name)
        if (
            isinstance(v, np.ndarray)
            and v.ndim == 2
            and v.dtype.kind == "f"
            and v.shape[1] in (2, 3)
        ):
            return v
    return None


def path_views(msg: Message) -> list[View]:
    """A global path (any message with an (N,2|3) float array, e.g. ``planner/path``)
    as a blue line 3 cm above the floor.
    """
    pts = path_points(msg)
    if pts is None:
        return []
    line = [(float(x), float(y), 0.03) for x, y in np.asarray(pts)[:, :2]]
    return [
        (
            "path",
            line_update(stamp(msg.stamp), "path", line, Color(r=0.2, g=0.5, b=1.0, a=1.0), 0.03),
        )
    ]


class ViewerState:
    """The little state the converters need across messages (the two paths)."""

    def __init__(self, history: int = HISTORY) -> None:
        self.true_path = PathHistory(history)
        self.est_path = PathHistory(history)

    def views(self, suffix: str, msg: Message) -> list[View]:
        """The viewer messages of one decoded wire message on key ``suffix``."""
        if isinstance(msg, Frame):
            return frame_views(msg)
        if isinstance(msg, GroundTruth):
            return truth_views(msg, self.true_path)
        if isinstance(msg, PoseEstimate):
            return estimate_views(msg, self.est_path)
        if isinstance(msg, ObjectLibrary):
            return library_views(msg)
        if isinstance(msg, CbfGrid):
            return grid_views(msg)
        if isinstance(msg, Plan):
            return plan_views(msg)
        if suffix.endswith("/path"):
            return path_views(msg)
        return []


VIEWED_SUFFIXES = frozenset(
    {
        "sim/frame",
        "sim/truth",
        "perception/pose",
        "mapper/objects",
        "cbf/grid",
        "controller/plan",
        "planner/path",
    }
)
"""Keys whose messages have viewer channels (``planner/path`` once it is in the contract)."""
