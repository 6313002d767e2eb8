"""Simulated runs for the perception tests: SimWorld frames straight into the core (no bus)."""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass
from typing import Any

import numpy as np

from services.foundation.camera import PinholeCamera
from services.foundation.scenario import SCENARIO_DIR, Scenario, load_scenario, parse_scenario
from services.foundation.se2 import Pose2
from services.perception.config import PerceptionSettings
from services.perception.core import FrameInput, Perception, PerceptionResult
from services.simulator.config import CameraSettings, OdometrySettings, SimulatorSettings
from services.simulator.world import RenderedFrame, SimWorld

SMALL = CameraSettings(width=160, height=120)
DRIFT = OdometrySettings(
    trans_mult_sigma=0.1, rot_mult_sigma=0.1, trans_add_sigma=0.01, rot_add_sigma=0.02
)
"""Odometry drift well above the simulator's default (5x relative, 5-10x additive)."""
HIGH = OdometrySettings(
    trans_mult_sigma=0.05,
    rot_mult_sigma=0.05,
    trans_add_sigma=0.01,
    rot_add_sigma=0.0175,
    reading_sigma_xy=0.03,
    reading_sigma_theta=0.026,
)
"""The odometry of compose/noise.toml's ``high`` preset (with 3 cm depth noise there)."""


def command(k: int, dt: float = 0.2) -> tuple[float, float, float]:
    """The fixed command of step k: forward at 0.4 m/s, weaving sideways and in heading."""
    t = k * dt
    return (0.4, 0.15 * math.sin(0.5 * t), 0.3 * math.sin(0.7 * t))


def corridor_frames(n: int) -> list[tuple[RenderedFrame, Pose2]]:
    """The first ``n`` frames of the corridor at 160x120 under :func:`command`, each with
    the odometry read just before it was rendered."""
    out = []
    with SimWorld(load_scenario("corridor"), SimulatorSettings(camera=SMALL)) as world:
        for k in range(n):
            odometry = world.odometry()
            out.append((world.render(), odometry))
            world.step(command(k))
    return out


def frame_input(frame: RenderedFrame, odometry: Pose2, masks: bool = True) -> FrameInput:
    i = frame.intrinsics
    camera = PinholeCamera(i.width, i.height, i.fx, i.fy, i.cx, i.cy, frame.T_base_camera)
    return FrameInput(
        stamp=frame.time,
        odometry=odometry,
        camera=camera,
        depth=frame.depth,
        rgb=frame.rgb,
        instance=frame.instance if masks else None,
        instances={x.instance_id: x.class_name for x in frame.instances} if masks else {},
    )


@dataclass
class Run:
    """Position errors (m) per frame of the published pose and of raw odometry."""

    errors: np.ndarray
    odometry_errors: np.ndarray
    results: list[PerceptionResult]

    @staticmethod
    def rmse(e: np.ndarray) -> float:
        return float(np.sqrt(np.mean(np.square(e))))

    @property
    def pose_rmse(self) -> float:
        return self.rmse(self.errors)

    @property
    def odometry_rmse(self) -> float:
        return self.rmse(self.odometry_errors)


def drive(
    scenario: Scenario,
    settings: PerceptionSettings,
    steps: int,
    camera: CameraSettings = SMALL,
    odometry: OdometrySettings = DRIFT,
    seed: int = 1,
    depth_noise_sigma: float = 0.01,
) -> Run:
    """Drive :func:`command` for ``steps`` frames; localise every frame."""
    sim = SimulatorSettings(
        camera=camera, odometry=odometry, seed=seed, depth_noise_sigma=depth_noise_sigma
    )
    core = Perception(settings)
    errors, odo_errors, results = [], [], []
    with SimWorld(scenario, sim) as world:
        for k in range(steps):
            frame = world.render()
            o = world.odometry()
            truth = world.truth().robot
            r = core.process(
                frame_input(
                    frame, Pose2(o.x, o.y, o.theta), masks=settings.segmenter == "ground_truth"
                )
            )
            results.append(r)
            errors.append(math.hypot(r.pose.x - truth.x, r.pose.y - truth.y))
            odo_errors.append(math.hypot(o.x - truth.x, o.y - truth.y))
            world.step(command(k))
    return Run(np.array(errors), np.array(odo_errors), results)


def pushed_cart_scenario() -> Scenario:
    """scene_change with a likely-dynamic cart ahead of the robot that is pushed away.

    A wheeled drawer (0.5 m deep, 1.5 m wide, the widest thing in view) stands 2.25 m
    ahead; from t = 1 s it is pushed 2 m along +x over 8 s (0.05 m per 0.2 s frame:
    slow enough to pass the outlier gate). A localiser that trusts it sees the robot
    move at 0.15 m/s instead of 0.4 m/s. Three flat-base drawers and the walls are the
    likely-static structure; the cart hides much of it.
    """
    data: dict[str, Any] = tomllib.loads((SCENARIO_DIR / "scene_change.toml").read_text())
    data["name"] = "pushed_cart"
    data["objects"][0].update(
        {
            "class": "drawer_wheeled",
            "size": [0.5, 1.5, 0.75],
            "position": [2.5, 0.3],
            "color": [0.85, 0.20, 0.15],
        }
    )
    data["objects"] += [
        {"name": "s1", "class": "drawer_static", "size": [0.5, 0.5, 0.75], "position": [2.5, -1.6]},
        {"name": "s2", "class": "drawer_static", "size": [0.5, 0.5, 0.75], "position": [5.0, -1.4]},
        {"name": "s3", "class": "drawer_static", "size": [0.5, 0.5, 0.75], "position": [6.5, 1.7]},
    ]
    data["events"] = [{"time": 1.0, "object": "drawer", "move_to": [4.5, 0.3], "duration": 8.0}]
    return parse_scenario(data)


__all__ = [
    "DRIFT",
    "HIGH",
    "SMALL",
    "Run",
    "command",
    "drive",
    "frame_input",
    "load_scenario",
    "pushed_cart_scenario",
]
