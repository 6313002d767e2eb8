"""Localisation in simulated runs: drift is corrected, a pushed dynamic object is ignored."""

from __future__ import annotations

from collections import Counter

import numpy as np
import pytest

from services.perception.config import PerceptionSettings
from services.simulator.config import CameraSettings
from tests.perception.perception_sim import HIGH, drive, load_scenario, pushed_cart_scenario

STEPS = 50  # 10 s at dt = 0.2 s: 4 m driven


def test_static_points_only_keep_the_error_bounded_when_a_dynamic_cart_is_pushed() -> None:
    scene = pushed_cart_scenario()
    static = drive(scene, PerceptionSettings(), STEPS)
    every = drive(scene, PerceptionSettings(use_all_points=True), STEPS)
    # same world and odometry in both runs
    np.testing.assert_array_equal(static.odometry_errors, every.odometry_errors)
    assert static.odometry_rmse > 0.06
    # likely-static only: bounded, below the odometry's error although the cart hides much
    assert static.pose_rmse < 0.055
    assert static.errors.max() < 0.08
    assert static.pose_rmse < 0.8 * static.odometry_rmse
    # all points: the cart drags the pose along with it, far worse than odometry
    assert every.pose_rmse > 0.3
    assert every.pose_rmse > 5.0 * static.pose_rmse
    assert every.errors[-1] > 0.4


@pytest.mark.parametrize("scenario", ["scene_change", "corridor"])
def test_corrected_pose_beats_drifting_odometry(scenario: str) -> None:
    run = drive(load_scenario(scenario), PerceptionSettings(), STEPS)
    assert run.odometry_rmse > 0.05
    assert run.pose_rmse < 0.3 * run.odometry_rmse
    reasons = Counter(r.reason for r in run.results)
    assert reasons["map_empty"] == 1  # only the first frame
    assert reasons["registered"] + reasons["partially_constrained"] >= 0.8 * STEPS


BEFORE_HIGH = {
    "icp": {"block_rows": 1, "coarse_correspondence": 0.1},
    "static_map": {"unregistered_margin": 0.001},
}
"""The localisation before the high preset was measured: no block averaging, no coarse
retry, every frame inserted into the static map."""


@pytest.mark.parametrize("scenario", ["scene_change", "corridor"])
def test_high_noise_preset_stays_within_a_few_centimetres(scenario: str) -> None:
    # 3 cm depth noise, 5 % drift, 3 cm / 1.5 deg error of every odometry reading
    scene = load_scenario(scenario)
    run = drive(scene, PerceptionSettings(), STEPS, odometry=HIGH, depth_noise_sigma=0.03)
    assert run.pose_rmse < 0.045
    reasons = Counter(r.reason for r in run.results)
    assert reasons["registered"] + reasons["partially_constrained"] >= STEPS - 1
    before = drive(
        scene,
        PerceptionSettings.model_validate(BEFORE_HIGH),
        STEPS,
        odometry=HIGH,
        depth_noise_sigma=0.03,
    )
    np.testing.assert_array_equal(before.odometry_errors, run.odometry_errors)
    assert before.pose_rmse > 1.5 * run.pose_rmse
    # the noisy walls it mapped failed most registrations
    assert Counter(r.reason for r in before.results)["too_few_matches"] > 20


def test_colour_segmenter_localises_as_well_as_the_masks() -> None:
    scene = load_scenario("scene_change")  # with its colours, as `semnav run` passes them
    table = scene.service_settings()["perception"]["color.table"]
    run = drive(
        scene,
        PerceptionSettings.model_validate({"segmenter": "color", "color": {"table": table}}),
        STEPS,
    )
    assert run.pose_rmse < 0.3 * run.odometry_rmse


def test_localisation_off_publishes_raw_odometry() -> None:
    run = drive(load_scenario("corridor"), PerceptionSettings(localise=False), 10)
    np.testing.assert_array_equal(run.errors, run.odometry_errors)
    assert {r.reason for r in run.results} == {"localisation_off"}


@pytest.mark.slow
@pytest.mark.parametrize("scenario", ["scene_change", "corridor"])
def test_long_run_at_full_resolution(scenario: str) -> None:
    run = drive(
        load_scenario(scenario),
        PerceptionSettings(),
        100,
        camera=CameraSettings(width=320, height=240),
    )
    assert run.pose_rmse < 0.3 * run.odometry_rmse
