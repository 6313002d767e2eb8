"""Simulator settings: defaults from the issue, validated ranges, unknown keys rejected."""

import math

import pytest
from pydantic import ValidationError

from services.simulator.config import CameraSettings, SimulatorSettings


def test_defaults() -> None:
    s = SimulatorSettings()
    assert (s.clock, s.dt, s.rate, s.scenario) == ("lockstep", 0.2, 5.0, "corridor")
    assert (s.camera.width, s.camera.height) == (320, 240)
    # 69 deg horizontal on a 4:3 image with square pixels
    expected = math.degrees(2 * math.atan(math.tan(math.radians(34.5)) * 0.75))
    assert s.camera.vfov_deg == pytest.approx(expected)
    assert s.renderer == "tiny"


def test_unknown_key_and_bad_ranges_name_the_field() -> None:
    with pytest.raises(ValidationError, match="depth_sigma"):
        SimulatorSettings(depth_sigma=0.01)  # type: ignore[call-arg]
    with pytest.raises(ValidationError, match="width"):
        CameraSettings(width=1280)
    with pytest.raises(ValidationError, match="far"):
        CameraSettings(far=0.5)
    with pytest.raises(ValidationError, match="depth_noise_sigma"):
        SimulatorSettings(depth_noise_sigma=-0.01)
    with pytest.raises(ValidationError, match="clock"):
        SimulatorSettings.model_validate({"clock": "fast"})
