"""A small synthetic RGB-D renderer for the mapper tests: axis-aligned boxes and a floor
seen by a pinhole camera (pure numpy ray-box intersection)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from services.foundation.camera import PinholeCamera
from services.mapper.observation import FrameObservation, Segment

F64 = npt.NDArray[np.float64]


@dataclass(frozen=True)
class Box:
    """Axis-aligned box: centre (x, y, z) and size (sx, sy, sz), metres."""

    instance_id: int
    class_name: str
    stationarity: int
    center: tuple[float, float, float]
    size: tuple[float, float, float]

    def moved(self, dx: float = 0.0, dy: float = 0.0) -> Box:
        cx, cy, cz = self.center
        return Box(
            self.instance_id, self.class_name, self.stationarity, (cx + dx, cy + dy, cz), self.size
        )


def drawer(
    instance_id: int = 1,
    x: float = 2.0,
    y: float = 0.0,
    stationarity: int = 0,
    class_name: str | None = None,
    size: tuple[float, float, float] = (0.5, 0.5, 0.8),
) -> Box:
    name = class_name or ("drawer_static" if stationarity else "drawer_wheeled")
    return Box(instance_id, name, stationarity, (x, y, size[2] / 2), size)


def camera(width: int = 160, height: int = 120, fov_deg: float = 70.0) -> PinholeCamera:
    f = 0.5 * width / np.tan(np.radians(fov_deg) / 2)
    return PinholeCamera(width, height, f, f, (width - 1) / 2, (height - 1) / 2, np.eye(4))


def look_at(eye: tuple[float, float, float], target: tuple[float, float, float]) -> F64:
    """T_world_camera of a camera at ``eye`` looking at ``target`` (world z up)."""
    e = np.asarray(eye, dtype=np.float64)
    forward = np.asarray(target, dtype=np.float64) - e
    forward /= np.linalg.norm(forward)
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    down = np.cross(forward, right)
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = right, down, forward, e
    return T


def render(
    boxes: list[Box],
    T_world_camera: F64,
    cam: PinholeCamera | None = None,
    noise_per_metre: float = 0.01,
    seed: int = 0,
    floor: bool = True,
    max_range: float = 6.0,
) -> FrameObservation:
    """Depth (z-depth, Gaussian noise sigma = noise_per_metre * depth), instance mask and
    world-frame segments of the boxes."""
    cam = cam or camera()
    rng = np.random.default_rng(seed)
    cols, rows = np.meshgrid(np.arange(cam.width), np.arange(cam.height))
    dir_c = np.stack(
        [(cols - cam.cx) / cam.fx, (rows - cam.cy) / cam.fy, np.ones_like(cols, dtype=float)],
        axis=-1,
    ).reshape(-1, 3)
    R, t = T_world_camera[:3, :3], T_world_camera[:3, 3]
    dir_w = dir_c @ R.T  # ray p(s) = t + s dir_w, s = z-depth
    n = dir_w.shape[0]
    depth = np.full(n, np.inf)
    inst = np.full(n, -1, dtype=np.int32)
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / dir_w
        for box in boxes:
            lo = np.asarray(box.center) - 0.5 * np.asarray(box.size)
            hi = np.asarray(box.center) + 0.5 * np.asarray(box.size)
            t1 = (lo - t) * inv
            t2 = (hi - t) * inv
            t_near = np.nanmax(np.minimum(t1, t2), axis=1)
            t_far = np.nanmin(np.maximum(t1, t2), axis=1)
            hit = (t_near <= t_far) & (t_near > 1e-6) & (t_near < depth)
            depth[hit] = t_near[hit]
            inst[hit] = box.instance_id
        if floor:
            s_floor = -t[2] / dir_w[:, 2]
            hit = (dir_w[:, 2] < 0) & (s_floor > 0) & (s_floor < depth)
            depth[hit] = s_floor[hit]
            inst[hit] = -1
    depth[depth > max_range] = 0.0
    inst[depth == 0.0] = -1
    valid = depth > 0
    noisy = depth.copy()
    noisy[valid] += rng.normal(0.0, 1.0, int(valid.sum())) * noise_per_metre * depth[valid]
    noisy[~np.isfinite(noisy)] = 0.0
    points_w = t + (dir_c * noisy[:, None]) @ R.T
    segments = []
    for box in boxes:
        mask = inst == box.instance_id
        if not mask.any():
            continue
        pts = points_w[mask].astype(np.float32)
        segments.append(
            Segment(box.instance_id, box.class_name, box.stationarity, pts, pts.mean(axis=0))
        )
    return FrameObservation(
        camera=cam,
        T_world_camera=T_world_camera,
        depth=noisy.reshape(cam.height, cam.width).astype(np.float32),
        instance=inst.reshape(cam.height, cam.width),
        segments=tuple(segments),
    )


def orbit_pose(i: int, target: tuple[float, float, float] = (2.0, 0.0, 0.4)) -> F64:
    """Camera 2 m in front of ``target`` (towards -x), 1.5 m high, swaying +-0.3 m."""
    sway = 0.3 * np.sin(0.7 * i)
    eye = (target[0] - 2.0, target[1] + sway, 1.5)
    return look_at(eye, target)
