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
``objects``                      SceneUpdate, boxes coloured by E[v]    ObjectLibrary/2 (a)
``cbf/grid``                     Grid, fields ``h`` (f32), ``object``   CbfGrid/2
``plan``                         SceneUpdate, line strip of the plan    Plan/1
``path``                         SceneUpdate, line strip                Path/1
==============================  =====================================  ======================

(a) the full library rebuilt from the ObjectLibrary/2 stream
(:class:`schemas.library.LibraryAssembler`): a recording that starts between key
libraries has its first ``objects`` message at the first key library it holds, and a
delta that cannot be rebuilt (a lost message) gives no viewer message until the next.

Frames: ``world`` (z up), ``base`` (true robot base), ``base_est`` (estimated base),
``camera`` (OpenCV optical frame, child of ``base``). An object's box is its TSDF's
near-surface voxels (``|distance| <= voxel_size``, observed) bounded in the object's own
frame (its position and heading); E[v] colours it from red (0.4, the pruning threshold)
to green (1.0).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

import numpy as np
from foxglove.messages import (
    CameraCalibration,
    Color,
    FrameTransform,
    PosesInFrame,
    RawImage,
    Timestamp,
    Vector3,
)

from schemas.library import LibraryAssembler
from schemas.messages import (
    CameraInfo,
    CbfGrid,
    Frame,
    GroundTruth,
    Message,
    ObjectLibrary,
    ObjectLibraryDelta,
    Plan,
    PoseEstimate,
)
from services.recorder.viewer_basics import (
    BASE,
    BASE_EST,
    CAMERA,
    HISTORY,
    WORLD,
    View,
    labelled_box,
    matrix_quaternion,
    planar_pose,
    replace_all,
    stamp,
    yaw_quaternion,
)
from services.recorder.viewer_map import grid_views, library_views, path_views, plan_views

# --- sensor -----------------------------------------------------------------------------


def _camera_image(
    cam: CameraInfo, ts: Timestamp, encoding: str, pixel_bytes: int, data: bytes
) -> RawImage:
    """One image of camera ``cam`` (frame ``camera``), ``data`` row by row."""
    return RawImage(
        timestamp=ts,
        frame_id=CAMERA,
        width=cam.width,
        height=cam.height,
        encoding=encoding,
        step=pixel_bytes * cam.width,
        data=data,
    )


def frame_views(f: Frame) -> list[View]:
    """RGB and depth images, the calibration and the camera mount of one frame."""
    cam, ts = f.camera, stamp(f.stamp)
    w, h = cam.width, cam.height
    rgb = _camera_image(cam, ts, "rgb8", 3, np.ascontiguousarray(f.rgb).tobytes())
    depth_f32 = np.ascontiguousarray(f.depth, dtype="<f4")
    depth = _camera_image(cam, ts, "32FC1", 4, depth_f32.tobytes())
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
        """Append a pose (world frame: m, m, rad), keeping the newest ``maxlen``."""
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
    entities = [
        labelled_box(
            ts,
            f"truth/{o.name}",
            planar_pose(o.position[0], o.position[1], o.heading, o.position[2]),
            Vector3(x=o.size[0], y=o.size[1], z=o.size[2]),
            Color(r=0.6, g=0.6, b=0.6, a=0.25),
            Vector3(x=o.position[0], y=o.position[1], z=o.position[2] + o.size[2] / 2 + 0.15),
            f"{o.name} ({o.class_name})",
            14.0,
            Color(r=0.8, g=0.8, b=0.8, a=1),
            {"class": o.class_name},
        )
        for o in g.objects
    ]
    out.append(("truth/objects", replace_all(ts, entities)))
    return out


def estimate_views(p: PoseEstimate, history: PathHistory) -> list[View]:
    """The estimated base's transform and path so far (``base_est``)."""
    return pose_views(p.stamp, p.x, p.y, p.theta, BASE_EST, "poses/estimated", history)


class ViewerState:
    """The little state the converters need across messages (the two paths)."""

    def __init__(self, history: int = HISTORY) -> None:
        self.true_path = PathHistory(history)
        self.est_path = PathHistory(history)
        self.libraries = LibraryAssembler()

    def views(self, suffix: str, msg: Message) -> list[View]:
        """The viewer messages of one decoded wire message on key ``suffix``.

        Raises :class:`schemas.library.LibraryStreamError` for an ObjectLibrary/2 that
        cannot be rebuilt (no key library yet, a lost message).
        """
        if isinstance(msg, ObjectLibraryDelta):
            return library_views(self.libraries.feed(msg))
        return self._views(suffix, msg)

    def _views(self, suffix: str, msg: Message) -> list[View]:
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
"""Keys whose messages have viewer channels."""
