"""The per-reading odometry error (``odometry.reading_sigma_*``): not integrated, seeded."""

from __future__ import annotations

import numpy as np
import pytest

from services.foundation.scenario import load_scenario
from services.simulator.config import OdometrySettings, SimulatorSettings
from services.simulator.world import SimWorld


def _odometry(odom: OdometrySettings, steps: int, seed: int = 3) -> np.ndarray:
    settings = SimulatorSettings(seed=seed, odometry=odom, max_time=1000.0)
    out = []
    with SimWorld(load_scenario("corridor"), settings) as world:
        for _ in range(steps):
            world.step((0.3, 0.0, 0.0))
            o = world.odometry()
            out.append((o.x, o.y, o.theta))
    return np.array(out)


def test_reading_error_is_added_per_reading_and_not_integrated() -> None:
    base = OdometrySettings(
        trans_mult_sigma=0.0, rot_mult_sigma=0.0, trans_add_sigma=0.0, rot_add_sigma=0.0
    )
    clean = _odometry(base, 200)
    noisy = _odometry(
        base.model_copy(update={"reading_sigma_xy": 0.03, "reading_sigma_theta": 0.02}), 200
    )
    err = noisy - clean
    assert np.std(err[:, 0]) == pytest_approx(0.03) and np.std(err[:, 1]) == pytest_approx(0.03)
    assert np.std(err[:, 2]) == pytest_approx(0.02)
    # not integrated: the error at the end is no larger than at the start
    assert np.abs(err[-50:, :2]).mean() < 2 * np.abs(err[:50, :2]).mean()
    assert np.corrcoef(err[:-1, 0], err[1:, 0])[0, 1] < 0.25
    again = _odometry(
        base.model_copy(update={"reading_sigma_xy": 0.03, "reading_sigma_theta": 0.02}), 200
    )
    np.testing.assert_array_equal(noisy, again)


def test_default_has_no_reading_error_and_keeps_the_drift_stream() -> None:
    default = OdometrySettings()
    assert default.reading_sigma_xy == 0.0 and default.reading_sigma_theta == 0.0
    a = _odometry(default, 30)
    b = _odometry(default.model_copy(update={"reading_sigma_xy": 1e-9}), 30)
    np.testing.assert_allclose(a, b, atol=1e-7)  # the drift draws are the same


def pytest_approx(sigma: float) -> object:
    return pytest.approx(sigma, rel=0.2)
