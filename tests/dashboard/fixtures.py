"""One realistic message of every stream the dashboard shows (narrow_gap-like scene)."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from schemas.library import key_library
from schemas.messages import (
    CameraInfo,
    CbfGrid,
    CbfParams,
    Frame,
    GaussBetaState,
    Goal,
    GroundTruth,
    InstanceInfo,
    MappedObject,
    Message,
    ObjectLibrary,
    ObservationCamera,
    Observations,
    Path,
    Plan,
    Pose,
    PoseEstimate,
    Segment,
    ServiceStatus,
    SimEvent,
    Stationarity,
    TruthObject,
    Tsdf,
)
from tests.schemas.samples import velocity_command

H, W = 48, 64
Box = tuple[tuple[float, float], float, str, Stationarity, float]
BOXES: dict[int, Box] = {  # id: (centre xy, half size, class, stationarity, E[v])
    0: ((3.0, 1.25), 0.25, "drawer_wheeled", 0, 0.6),
    1: ((3.0, -1.25), 0.25, "drawer_static", 1, 0.95),
}
T_BASE_CAMERA = np.array(
    [[0.0, 0.0, 1.0, 0.2], [-1.0, 0.0, 0.0, 0.0], [0.0, -1.0, 0.0, 0.4], [0.0, 0.0, 0.0, 1.0]]
)


def box_sdf(
    p: NDArray[np.float64], centre: NDArray[np.float64], half: NDArray[np.float64]
) -> NDArray[np.float64]:
    """Signed distance of points (..., k) to an axis-aligned box, positive outside."""
    q = np.abs(p - centre) - half
    outside = np.linalg.norm(np.maximum(q, 0.0), axis=-1)
    inside = np.minimum(q.max(axis=-1), 0.0)
    return np.asarray(outside + inside)


def box_tsdf(
    centre: tuple[float, float, float], half: float, voxel: float = 0.05, pad: float = 0.2
) -> Tsdf:
    """A TSDF of a cube with side 2*half, voxels in [centre - half - pad, + ...]."""
    n = round(2 * (half + pad) / voxel) + 1
    origin = np.asarray(centre) - (half + pad)
    idx = np.stack(np.meshgrid(np.arange(n), np.arange(n), np.arange(n), indexing="ij"), -1)
    p = origin + idx * voxel
    d = box_sdf(p, np.asarray(centre), np.full(3, half))
    return Tsdf(
        origin=[float(v) for v in origin],
        voxel_size=voxel,
        distance=np.clip(d, -0.3, 0.3).astype(np.float32),
        weight=np.ones((n, n, n), np.float32),
    )


def cbf_grid(res: float = 0.05) -> CbfGrid:
    """Semantic-mode h of the two boxes with the paper's parameters (docs/math.md section 2)."""
    theta_zero, cutoff, b, lc, ls = 0.15, 1.8, 0.75, 3.0, 2.0
    xs = np.arange(0.0, 6.0 + 1e-9, res)
    ys = np.arange(-3.0, 3.0 + 1e-9, res)
    X, Y = np.meshgrid(xs, ys)
    P = np.stack([X, Y], -1)
    hs, ids = [], []
    for oid, (c, half, _cls, s, ev) in BOXES.items():
        d = np.maximum(box_sdf(P, np.asarray(c), np.full(2, half)) - theta_zero, 0.0)
        hs.append(lc * ev * d - (ls * (1 - s) + s) * b)
        ids.append(oid)
    stack = np.stack(hs)
    h = np.minimum(stack.min(axis=0), cutoff).astype(np.float32)
    object_id = np.asarray(ids, dtype=np.int32)[stack.argmin(axis=0)]
    return CbfGrid(
        stamp=4.0,
        frame_seq=20,
        origin=[0.0, -3.0],
        resolution=res,
        h=h,
        object_id=object_id.astype(np.int32),
        mode="semantic",
        params=CbfParams(
            theta_z=1.0, theta_zero=theta_zero, cutoff=cutoff, bias=b, lambda_c=lc, lambda_s=ls
        ),
        library_seq=7,
        library_stamp=4.0,
        library_frame_seq=20,
    )


def messages() -> dict[str, Message]:
    """Suffix -> one message of every stream (status under ``status/simulator``)."""
    rng = np.random.default_rng(0)
    yy, xx = np.mgrid[0:H, 0:W]
    rgb = np.stack([xx * 4, yy * 5, np.full_like(xx, 128)], -1).astype(np.uint8)
    depth = (1.0 + 0.05 * xx).astype(np.float32)
    depth[:4] = 0.0
    instance = np.where(xx < W // 2, 0, 1).astype(np.int32)
    camera = CameraInfo(
        width=W, height=H, fx=45.0, fy=45.0, cx=W / 2, cy=H / 2, T_base_camera=T_BASE_CAMERA
    )
    robot = Pose(x=1.0, y=0.2, theta=0.3)
    segments = []
    for oid, (c, half, cls, s, _ev) in BOXES.items():
        pts = np.c_[
            np.full(200, c[0] - half),
            rng.uniform(c[1] - half, c[1] + half, 200),
            rng.uniform(0.0, 0.75, 200),
        ].astype(np.float32)
        segments.append(
            Segment(
                instance_id=oid,
                class_name=cls,
                stationarity=s,
                points=pts,
                centroid=[float(v) for v in pts.mean(axis=0)],
            )
        )
    T_wc = np.eye(4)
    T_wc[:3, :3] = T_BASE_CAMERA[:3, :3]
    T_wc[:3, 3] = [1.2, 0.2, 0.4]
    objects = [
        MappedObject(
            id=oid,
            class_name=cls,
            stationarity=s,
            position=[c[0], c[1], 0.375],
            heading=0.0,
            consistency=ev,
            state=GaussBetaState(mu=0.0, sigma=0.05, alpha=5.0, beta=1.0),
            n_observations=12 + oid,
            last_seen=3.8,
            tsdf=box_tsdf((c[0], c[1], 0.375), half),
        )
        for oid, (c, half, cls, s, ev) in BOXES.items()
    ]
    T = 5
    states = np.c_[np.linspace(1.0, 2.0, T + 1), np.linspace(0.2, 0.0, T + 1), np.zeros(T + 1)]
    return {
        "sim/frame": Frame(
            stamp=4.0,
            frame_seq=20,
            rgb=rgb,
            depth=depth,
            instance=instance,
            instances=[
                InstanceInfo(instance_id=0, class_name="drawer_wheeled"),
                InstanceInfo(instance_id=1, class_name="drawer_static"),
            ],
            camera=camera,
            odometry=Pose(x=1.02, y=0.21, theta=0.31),
        ),
        "sim/truth": GroundTruth(
            stamp=4.0,
            frame_seq=20,
            robot=robot,
            objects=[
                TruthObject(
                    instance_id=oid,
                    name=f"drawer_{oid}",
                    class_name=cls,
                    position=[c[0], c[1], 0.375],
                    heading=0.0,
                    size=[2 * half, 2 * half, 0.75],
                )
                for oid, (c, half, cls, _s, _e) in BOXES.items()
            ],
            collisions=0,
            in_collision=False,
            clearance=1.2,
        ),
        "sim/events": SimEvent(
            stamp=3.0,
            frame_seq=15,
            kind="object_move_started",
            object_name="drawer_0",
            position=[3.0, 1.25, 0.375],
        ),
        "perception/observations": Observations(
            stamp=4.0,
            frame_seq=20,
            pose=robot,
            camera=ObservationCamera(**camera.model_dump(), T_world_camera=T_wc),
            depth=depth,
            instance=instance,
            segments=segments,
        ),
        "perception/pose": PoseEstimate(
            stamp=4.0, frame_seq=20, x=1.01, y=0.19, theta=0.29, localisation="registered"
        ),
        # as the mapper sends it: ObjectLibrary/2 (a key library)
        "mapper/objects": key_library(
            ObjectLibrary(stamp=4.0, frame_seq=20, objects=objects), "test-mapper"
        ),
        "cbf/grid": cbf_grid(),
        "controller/cmd_vel": velocity_command(
            0.4, -0.05, solve_ms=3.5, h=0.9, pose_seq=20, grid_seq=7, stamp=4.0, frame_seq=20
        ),
        "controller/plan": Plan(
            stamp=4.0,
            frame_seq=20,
            states=states,
            inputs=np.zeros((T, 3)),
            h=np.linspace(0.9, 0.5, T + 1),
            dt=0.2,
            gamma=0.1,
            controller="cbf",
        ),
        "planner/path": Path(
            stamp=4.0,
            frame_seq=20,
            status="ok",
            goal=[6.0, 0.0],
            waypoints=np.array([[1.0, 0.2], [3.0, -0.6], [6.0, 0.0]]),
            length=5.2,
            cost=5.9,
            library_seq=20,
            planned_stamp=3.0,
            reason="map",
        ),
        "goal": Goal(x=6.0, y=0.0, tolerance=0.2),
        "status/simulator": ServiceStatus(
            service="simulator",
            state="running",
            rate_hz=5.0,
            counters={"received": 10, "rejected": 2},
        ),
    }
