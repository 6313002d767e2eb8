"""The POCD filter against docs/math.md section 1: check values, k rule, cap, forced update."""

from __future__ import annotations

import math

import pytest

from services.mapper.config import MapperSettings
from services.mapper.consistency import (
    GaussBeta,
    choose_k,
    forced_outlier,
    inlier_weight,
    is_inlier,
    measurement_update,
    update,
)
from services.mapper.errors import MapperError

PRIOR = GaussBeta(mu=0.0, sigma2=0.25, alpha=2.0, beta=1.0)


def filt(tau: float, delta_max: float = 4.0) -> MapperSettings:
    """The mapper's settings at the defaults but ``tau`` and ``delta_max``."""
    return MapperSettings(tau=tau, delta_max=delta_max)


@pytest.mark.parametrize(
    ("delta", "s", "weight", "want"),
    [
        pytest.param(
            0.05,
            1,
            0.9672187429,
            GaussBeta(
                mu=0.0416904631, sigma2=0.041606592737, alpha=5.7301542895, beta=0.9917511333
            ),
            id="static-inlier",
        ),
        pytest.param(
            1.5,
            0,
            0.0577026742,
            GaussBeta(mu=0.0746155269, sigma2=0.32848219716, alpha=1.9728651480, beta=4.7385301422),
            id="dynamic-outlier",
        ),
    ],
)
def test_check_value(delta: float, s: int, weight: float, want: GaussBeta) -> None:
    """docs/math.md's two check measurements of PRIOR (k = 3, tau = 0.2, delta_max = 4, cap 25):
    the inlier weight and every parameter of the updated state, to 1e-8."""
    new = update(PRIOR, delta=delta, s=s, k=3, tau=0.2, delta_max=4.0, cap=25.0)
    assert inlier_weight(PRIOR, delta, s, 3, 0.2, 4.0) == pytest.approx(weight, abs=1e-8)
    assert new.mu == pytest.approx(want.mu, abs=1e-8)
    assert new.sigma2 == pytest.approx(want.sigma2, abs=1e-8)
    assert new.alpha == pytest.approx(want.alpha, abs=1e-8)
    assert new.beta == pytest.approx(want.beta, abs=1e-8)


def test_rule_picks_the_k_of_the_check_values() -> None:
    """The k = 0 inlier test classifies both check measurements as docs/math.md uses them."""
    first = measurement_update(PRIOR, 0.05, 1, filt(0.2))
    assert first.inlier and first.k == 3.0
    assert first.state.alpha == pytest.approx(5.7301542895, abs=1e-8)
    second = measurement_update(PRIOR, 1.5, 0, filt(0.2))
    assert not second.inlier and second.k == 3.0
    assert second.state.beta == pytest.approx(4.7385301422, abs=1e-8)
    assert choose_k(0, True, 3.0) == 0.0 and choose_k(0, False, 3.0) == 3.0
    assert choose_k(1, True, 3.0) == 3.0 and choose_k(1, False, 3.0) == 0.0


def test_inlier_test_is_c1_ge_c2_at_k0() -> None:
    # E[v] N(Delta | mu, tau^2 + sigma^2) >= (1 - E[v]) / (2 Delta_max), solved for Delta
    var = 0.2**2 + 0.25
    ev = PRIOR.expected_v
    edge = math.sqrt(-2 * var * math.log((1 - ev) / 8 / ev * math.sqrt(2 * math.pi * var)))
    assert is_inlier(PRIOR, edge - 1e-6, 0.2, 4.0)
    assert not is_inlier(PRIOR, edge + 1e-6, 0.2, 4.0)
    assert is_inlier(PRIOR, -(edge - 1e-6), 0.2, 4.0)


def test_counter_cap_keeps_expectation() -> None:
    state = GaussBeta(0.0, 0.01, 24.0, 1.0)
    uncapped = update(state, 0.0, 1, 3, 0.05, 4.0, cap=1e9)
    capped = update(state, 0.0, 1, 3, 0.05, 4.0, cap=25.0)
    assert uncapped.alpha > 25.0
    assert max(capped.alpha, capped.beta) == pytest.approx(25.0, rel=1e-12)
    assert capped.expected_v == pytest.approx(uncapped.expected_v, rel=1e-12)


def test_static_rises_faster_than_dynamic_and_falls_slower() -> None:
    static, dynamic = PRIOR, PRIOR
    for _ in range(10):
        static = measurement_update(static, 0.02, 1, filt(0.03)).state
        dynamic = measurement_update(dynamic, 0.02, 0, filt(0.03)).state
    assert static.expected_v > 0.97
    assert PRIOR.expected_v < dynamic.expected_v < static.expected_v - 0.04
    s_ev, d_ev = static.expected_v, dynamic.expected_v
    for _ in range(3):
        static = measurement_update(static, 0.3, 1, filt(0.03)).state
        dynamic = measurement_update(dynamic, 0.3, 0, filt(0.03)).state
    assert dynamic.expected_v < 0.5 and static.expected_v > 0.85
    assert s_ev - static.expected_v < d_ev - dynamic.expected_v


def test_forced_outlier_lowers_consistency_only() -> None:
    state = GaussBeta(0.02, 0.001, 20.0, 1.0)
    result = forced_outlier(state, filt(0.03))
    assert not result.inlier and result.k == 3.0 and result.C1 == 0.0
    assert result.state.mu == pytest.approx(state.mu, abs=1e-12)
    assert result.state.sigma2 == pytest.approx(state.sigma2, rel=1e-9)
    # outlier with s = 0, k = 3: E[v] = alpha / (alpha + beta + 4)
    assert result.state.expected_v == pytest.approx(20.0 / 25.0, rel=1e-9)


def test_bad_arguments_are_named() -> None:
    with pytest.raises(MapperError, match="stationarity"):
        update(PRIOR, 0.0, 2, 3, 0.2, 4.0, 25.0)
    with pytest.raises(MapperError, match="tau"):
        update(PRIOR, 0.0, 1, 3, 0.0, 4.0, 25.0)
    with pytest.raises(MapperError, match="sigma2"):
        update(GaussBeta(0.0, 0.0, 1.0, 1.0), 0.0, 1, 3, 0.2, 4.0, 25.0)


def test_long_runs_of_updates_stay_finite_and_inside_the_unit_interval() -> None:
    """A wall seen at 5 Hz for minutes: thousands of k = 3 inlier updates (and a vanished
    dynamic object: thousands of k = 3 outliers) must neither raise nor reach 0 or 1."""
    from services.mapper.consistency import COUNT_FLOOR, GaussBeta, update

    static = GaussBeta(mu=0.0, sigma2=0.25, alpha=2.0, beta=1.0)
    gone = GaussBeta(mu=0.0, sigma2=0.25, alpha=2.0, beta=1.0)
    for _ in range(3000):
        static = update(static, 0.01, 1, 3.0, 0.03, 4.0, 25.0)
        gone = update(gone, 3.0, 0, 3.0, 0.03, 4.0, 25.0)
    for st in (static, gone):
        assert min(st.alpha, st.beta) >= COUNT_FLOOR and max(st.alpha, st.beta) <= 25.0 + 1e-9
        assert 0.0 < st.expected_v < 1.0 and st.sigma2 > 0.0
    assert static.expected_v > 0.9999 and gone.expected_v < 1e-3
