"""Back-projection lands points on the known surfaces; voxel averaging."""

from __future__ import annotations

import numpy as np
import pytest

from services.foundation.camera import PinholeCamera
from services.foundation.errors import CameraError
from services.foundation.scenario import parse_scenario
from services.foundation.se2 import Pose2
from services.perception.backproject import backproject, transform, valid_depth, voxel_average
from services.perception.errors import PerceptionError
from services.simulator.config import SimulatorSettings
from services.simulator.world import SimWorld
from tests.perception.perception_sim import SMALL, frame_input

# the simulator's mount: optical axis along base x, 0.2 m ahead, 0.4 m up
R_BASE_CAMERA = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
T_BC = np.eye(4)
T_BC[:3, :3] = R_BASE_CAMERA
T_BC[:3, 3] = [0.2, 0.0, 0.4]
CAMERA = PinholeCamera(80, 60, 60.0, 60.0, 40.0, 29.0, T_BC)
WALL_X = 2.5  # m, base frame: a wall plane x = 2.5 ahead; the floor is z = 0


def synthetic_depth(sigma: float, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Depth of a wall x = WALL_X and the floor z = 0 seen by CAMERA; also which is the wall."""
    u = (np.arange(CAMERA.width) - CAMERA.cx) / CAMERA.fx
    v = (np.arange(CAMERA.height) - CAMERA.cy) / CAMERA.fy
    rays = np.stack(np.broadcast_arrays(u[None, :], v[:, None], np.ones((1, 1))), axis=-1)
    d = rays @ R_BASE_CAMERA.T  # base-frame ray per pixel, camera z = 1
    s_wall = (WALL_X - 0.2) / d[..., 0]
    with np.errstate(divide="ignore"):
        s_floor = np.where(d[..., 2] < 0, -0.4 / d[..., 2], np.inf)
    wall = s_wall < s_floor
    depth = np.where(wall, s_wall, s_floor)
    noise = np.random.default_rng(seed).standard_normal(depth.shape) * sigma
    return (depth + noise).astype(np.float32), wall


def test_noise_free_points_lie_exactly_on_the_wall_and_the_floor() -> None:
    depth, wall = synthetic_depth(0.0)
    p = transform(T_BC, backproject(depth, CAMERA))
    assert wall.sum() > 1000 and (~wall).sum() > 500
    np.testing.assert_allclose(p[wall][:, 0], WALL_X, atol=1e-5)
    np.testing.assert_allclose(p[~wall][:, 2], 0.0, atol=1e-5)


def test_noisy_points_lie_on_the_surfaces_to_within_the_noise() -> None:
    sigma = 0.01
    depth, wall = synthetic_depth(sigma, seed=4)
    p = transform(T_BC, backproject(depth, CAMERA))
    dx = p[wall][:, 0] - WALL_X  # the ray's x component is <= 1: |dx| <= |depth noise|
    assert abs(float(dx.mean())) < 0.001
    assert 0.8 * sigma < float(dx.std()) < 1.01 * sigma
    assert float(np.abs(dx).max()) < 5 * sigma
    dz = p[~wall][:, 2]
    assert abs(float(dz.mean())) < 0.001 and float(np.abs(dz).max()) < 5 * sigma


def test_rendered_frame_lands_on_the_scene_with_the_published_intrinsics() -> None:
    """TinyRenderer's principal point is (W/2, H/2 - 1): the published one puts the floor
    at z = 0 and the wall face at its true place; pixel centres ((H-1)/2) would tilt them."""
    scene = parse_scenario(
        {
            "name": "wall",
            "robot": {"start": [0.0, 0.0, 0.3]},
            "goal": {"position": [50.0, 0.0]},
            "objects": [
                {"name": "w", "class": "wall", "size": [0.2, 20.0, 1.0], "position": [2.6, 0.0]}
            ],
        }
    )
    with SimWorld(scene, SimulatorSettings(camera=SMALL, depth_noise_sigma=0.01)) as world:
        f = world.render()
    cam = frame_input(f, Pose2(0.0, 0.0, 0.0)).camera
    assert cam is not None
    p = transform(f.T_world_camera, backproject(f.depth, cam))
    ok = f.depth > 0
    wall = ok & (f.instance == 0)
    floor = ok & (f.instance < 0)
    dx = p[wall][:, 0] - 2.5
    assert wall.sum() > 2000 and abs(float(dx.mean())) < 0.002 and float(dx.std()) < 0.012
    z = p[floor][:, 2]
    assert floor.sum() > 2000 and abs(float(z.mean())) < 0.002
    wrong = PinholeCamera(
        cam.width, cam.height, cam.fx, cam.fy, cam.cx, (cam.height - 1) / 2, cam.T_base_camera
    )
    z_wrong = transform(f.T_world_camera, backproject(f.depth, wrong))[floor][:, 2]
    assert abs(float(z_wrong.mean())) > 0.005


def test_valid_depth_drops_no_return_nan_negative_and_far() -> None:
    d = np.array([[0.0, np.nan, -1.0, 1.0, 3.0, 3.5, np.inf]], dtype=np.float32)
    assert valid_depth(d, 3.0).tolist() == [[False, False, False, True, True, False, False]]


def test_backproject_rejects_a_depth_of_the_wrong_shape() -> None:
    with pytest.raises(PerceptionError, match="depth: shape"):
        backproject(np.ones((10, 10), np.float32), CAMERA)


def test_voxel_average_keeps_labels_apart_and_averages() -> None:
    pts = np.array(
        [[0.01, 0.01, 0.01], [0.03, 0.03, 0.03], [0.02, 0.02, 0.02], [0.2, 0.0, 0.0]],
        dtype=np.float32,
    )
    labels = np.array([0, 0, 1, 0], dtype=np.int32)
    c, lab, n = voxel_average(pts, labels, 0.05)
    assert lab.tolist() == [0, 0, 1] and n.tolist() == [2, 1, 1]
    np.testing.assert_allclose(c[0], [0.02, 0.02, 0.02], atol=1e-7)
    np.testing.assert_allclose(c[1], [0.2, 0.0, 0.0], atol=1e-7)
    np.testing.assert_allclose(c[2], [0.02, 0.02, 0.02], atol=1e-7)
    with pytest.raises(PerceptionError, match="voxel_size"):
        voxel_average(pts, labels, 0.0)


def test_camera_model_takes_rigid_mounts_only() -> None:
    nearly = T_BC.copy()
    nearly[:3, :3] += 1e-8  # within the tolerance
    PinholeCamera(80, 60, 60.0, 60.0, 40.0, 29.0, nearly)
    for bad in (np.diag([2.0, 1.0, 1.0, 1.0]), T_BC * [[1.0], [1.0], [1.0], [0.5]]):
        with pytest.raises(CameraError, match="rigid"):
            PinholeCamera(80, 60, 60.0, 60.0, 40.0, 29.0, bad)
