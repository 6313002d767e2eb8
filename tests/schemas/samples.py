"""One valid instance of every message model, with small but non-trivial arrays."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from schemas import messages as m

H, W = 6, 8
RNG = np.random.default_rng(7)


def camera(world: bool = False) -> dict[str, object]:
    cam: dict[str, object] = {
        "width": W,
        "height": H,
        "fx": 4.0,
        "fy": 4.0,
        "cx": 3.5,
        "cy": 2.5,
        "T_base_camera": np.eye(4),
    }
    if world:
        T = np.eye(4)
        T[:3, 3] = [1.0, 2.0, 0.4]
        cam["T_world_camera"] = T
    return cam


def centred_camera(
    width: int, height: int, f: float, T_base_camera: np.ndarray | None = None
) -> dict[str, object]:
    """CameraInfo fields of a ``width`` x ``height`` px pinhole camera with focal length
    ``f`` px in x and y and its principal point at (width / 2, height / 2) px;
    T_base_camera (4, 4) identity unless given."""
    return {
        "width": width,
        "height": height,
        "fx": f,
        "fy": f,
        "cx": width / 2,
        "cy": height / 2,
        "T_base_camera": np.eye(4) if T_base_camera is None else T_base_camera,
    }


def frame() -> m.Frame:
    inst = np.full((H, W), -1, np.int32)
    inst[2:4, 3:6] = 5
    return m.Frame(
        stamp=1.2,
        frame_seq=6,
        rgb=RNG.integers(0, 255, (H, W, 3), dtype=np.uint8),
        depth=RNG.uniform(0.0, 3.0, (H, W)).astype(np.float32),
        instance=inst,
        instances=[m.InstanceInfo(instance_id=5, class_name="drawer_static")],
        camera=m.CameraInfo.model_validate(camera()),
        odometry=m.Pose(x=0.1, y=-0.2, theta=0.3),
    )


def truth() -> m.GroundTruth:
    return m.GroundTruth(
        robot=m.Pose(x=0.0, y=0.0, theta=0.0),
        objects=[
            m.TruthObject.model_validate(
                {
                    "instance_id": 0,
                    "name": "wall_n",
                    "class_name": "wall",
                    "position": [0.0, 2.0, 0.5],
                    "heading": 0.0,
                    "size": [6.0, 0.1, 1.0],
                }
            )
        ],
        collisions=1,
        in_collision=False,
        clearance=0.42,
    )


def library() -> m.ObjectLibrary:
    d = RNG.normal(0.0, 0.1, (4, 3, 2)).astype(np.float32)
    return m.ObjectLibrary(
        objects=[
            m.MappedObject(
                id=3,
                class_name="drawer_wheeled",
                stationarity=0,
                position=[1.0, 0.5, 0.3],
                heading=0.1,
                consistency=0.67,
                state=m.GaussBetaState(mu=0.0, sigma=0.5, alpha=2.0, beta=1.0),
                n_observations=4,
                last_seen=3.2,
                tsdf=m.Tsdf(
                    origin=[0.5, 0.2, 0.025],
                    voxel_size=0.05,
                    distance=d,
                    weight=np.ones_like(d),
                ),
            )
        ]
    )


def library_delta() -> m.ObjectLibraryDelta:
    """A delta: object 3 carries a changed TSDF, object 5 refers to version 2 it had."""
    full = library().objects[0]
    common = {n: getattr(full, n) for n in m.MappedObject.model_fields if n != "tsdf"}
    return m.ObjectLibraryDelta(
        stamp=3.4,
        frame_seq=17,
        map_stamp=3.4,
        key=False,
        stream="5f0c2a9e71d3b864",
        objects=[
            m.LibraryObject(**common, tsdf_version=7, tsdf=full.tsdf),
            m.LibraryObject(**{**common, "id": 5, "consistency": 0.9}, tsdf_version=2),
        ],
    )


def one_segment_observations(
    points: np.ndarray,
    *,
    instance_id: int = 0,
    class_name: str = "wall",
    stationarity: m.Stationarity = 1,
    centroid: tuple[float, float, float] = (0.0, 0.1, 0.2),
    **fields: Any,
) -> m.Observations:
    """Observations of one segment: ``points`` float32 (N, 3) world frame, m, of instance
    ``instance_id`` (class ``class_name``, ``stationarity``) with ``centroid`` (m); pose
    (0.1, 0.2, 0), the posed :func:`camera`, depth 1 m and instance 0 on H x W unless
    ``fields`` say otherwise (any other field, header fields too)."""
    values: dict[str, Any] = dict(
        pose={"x": 0.1, "y": 0.2, "theta": 0.0},
        camera=camera(world=True),
        depth=np.ones((H, W), np.float32),
        instance=np.zeros((H, W), np.int32),
    )
    segment = m.Segment(
        instance_id=instance_id,
        class_name=class_name,
        stationarity=stationarity,
        points=points,
        centroid=list(centroid),
    )
    return m.Observations(segments=[segment], **(values | fields))


def observations() -> m.Observations:
    return one_segment_observations(RNG.normal(size=(5, 3)).astype(np.float32))


def grid() -> m.CbfGrid:
    h = RNG.uniform(-1.0, 1.8, (5, 7)).astype(np.float32)
    return m.CbfGrid(
        origin=[-1.0, -2.0],
        resolution=0.05,
        h=h,
        object_id=np.full((5, 7), -1, np.int32),
        mode="semantic",
        params=m.CbfParams.model_validate(
            {
                "theta_z": 0.6,
                "theta_zero": 0.15,
                "cutoff": 1.8,
                "bias": 0.75,
                "lambda_c": 3.0,
                "lambda_s": 2.0,
            }
        ),
        library_seq=9,
        library_stamp=1.2,
        library_frame_seq=6,
        library_source="mapper",
        degraded="library seq 10 rejected: objects: duplicate id 3",
    )


def velocity_command(
    vx: float = 0.0, vy: float = 0.0, omega: float = 0.0, **fields: Any
) -> m.VelocityCommand:
    """A VelocityCommand of ``vx``, ``vy`` (m/s) and ``omega`` (rad/s), world frame, with
    status "ok", 0 ms solve, no map (``h`` None) and no pose or grid used (seq -1) unless
    ``fields`` say otherwise (any other field, header fields too)."""
    values: dict[str, Any] = dict(status="ok", solve_ms=0.0, h=None, pose_seq=-1, grid_seq=-1)
    return m.VelocityCommand(vx=vx, vy=vy, omega=omega, **(values | fields))


def path(**fields: Any) -> m.Path:
    """A Path: status "ok", 3 waypoints from (0, 0) to the goal (4, 1), 4.56 m long, cost
    5.1, planned at t = 1.2 s on library 7 for the reason "first", unless ``fields`` say
    otherwise (any other field, header fields too)."""
    values: dict[str, Any] = dict(
        status="ok",
        goal=[4.0, 1.0],
        waypoints=np.array([[0.0, 0.0], [2.0, 1.5], [4.0, 1.0]]),
        length=4.56,
        cost=5.1,
        library_seq=7,
        planned_stamp=1.2,
        reason="first",
    )
    return m.Path(**(values | fields))


def plan() -> m.Plan:
    return m.Plan(
        states=RNG.normal(size=(4, 3)),
        inputs=RNG.normal(size=(3, 3)),
        h=RNG.normal(size=4),
        dt=0.2,
        gamma=0.1,
        controller="cbf",
    )


SAMPLES: dict[type[m.Message], Callable[[], m.Message]] = {
    m.Frame: frame,
    m.GroundTruth: truth,
    m.SimEvent: lambda: m.SimEvent(
        kind="object_moved", object_name="drawer", position=[1.0, 0.0, 0.3], reason="scripted push"
    ),
    m.PoseEstimate: lambda: m.PoseEstimate(x=1.0, y=2.0, theta=-0.5, localisation="registered"),
    m.Observations: observations,
    m.ObjectLibrary: library,
    m.ObjectLibraryDelta: library_delta,
    m.LibraryRequest: lambda: m.LibraryRequest(reason="object 5: TSDF version 2 not held"),
    m.CbfGrid: grid,
    m.Goal: lambda: m.Goal(x=3.0, y=0.0, tolerance=0.25),
    m.VelocityCommand: lambda: velocity_command(
        0.1, -0.2, solve_ms=1.5, h=0.3, pose_seq=4, grid_seq=2
    ),
    m.Plan: plan,
    m.Path: path,
    m.ServiceStatus: lambda: m.ServiceStatus(
        service="cbf", state="running", rate_hz=5.0, counters={"received": 3}
    ),
    m.SettingsUpdate: lambda: m.SettingsUpdate(
        service="cbf", values={"lambda_c": 2.5, "mode": "geometric"}
    ),
    m.SimControl: lambda: m.SimControl(action="trigger_event", event=0),
    m.Reset: lambda: m.Reset(
        run_id="episode-7",
        settings={
            "simulator": {"scenario": "/tmp/s.toml", "seed": 3},
            "cbf": {"mode": "geometric"},
        },
        from_defaults=True,
    ),
}
assert set(SAMPLES) == set(m.MESSAGES), "every message model needs a sample"
