"""PinholeCamera.of: the wire camera of a Frame or an Observations, checked once."""

from __future__ import annotations

import numpy as np
import pytest

from schemas.messages import CameraInfo, ObservationCamera
from services.foundation.camera import PinholeCamera
from services.foundation.errors import CameraError
from tests.schemas.samples import camera


def test_of_takes_every_intrinsic_and_the_mount() -> None:
    T = np.eye(4)
    T[:3, 3] = [0.2, 0.0, 0.4]
    info = CameraInfo.model_validate({**camera(), "fx": 5.0, "cy": 2.25, "T_base_camera": T})
    cam = PinholeCamera.of(info)
    assert (cam.width, cam.height, cam.fx, cam.fy, cam.cx, cam.cy) == (
        info.width,
        info.height,
        5.0,
        4.0,
        3.5,
        2.25,
    )
    assert np.array_equal(cam.T_base_camera, T)
    assert cam.T_base_camera.dtype == np.float64


def test_of_an_observation_camera_uses_the_mount_not_the_world_pose() -> None:
    info = ObservationCamera.model_validate(camera(world=True))
    cam = PinholeCamera.of(info)
    assert np.array_equal(cam.T_base_camera, np.eye(4))
    assert not np.array_equal(info.T_world_camera, np.eye(4))


def test_of_refuses_a_mount_that_is_not_rigid() -> None:
    info = CameraInfo.model_validate({**camera(), "T_base_camera": np.diag([2.0, 1.0, 1.0, 1.0])})
    with pytest.raises(CameraError, match="T_base_camera: not a rigid transform"):
        PinholeCamera.of(info)
