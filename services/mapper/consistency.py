"""POCD Gaussian-Beta consistency filter (docs/math.md section 1), computed in log space.

Choice of k (the paper leaves the order open; docs/math.md section 1 states this one). A
measurement is classified *before* the semantic evidence is applied: C1 and C2 are
computed with k = 0 (geometry and the current belief alone), and it is an inlier when
C1 >= C2. k is then read from the table
(likely-dynamic: inlier 0, outlier 3; likely-static: inlier 3, outlier 0) and the update
is run with that k. With k = 0, eta1 = E[v] and eta2 = 1 - E[v], so the test reads
``E[v] N(Delta | mu, tau^2 + sigma^2) >= (1 - E[v]) / (2 Delta_max)``. The two check
values of docs/math.md are classified this way as inlier (s=1, k=3) and outlier (s=0, k=3).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from scipy.special import betaln

from .config import MapperSettings
from .errors import MapperError


@dataclass(frozen=True)
class GaussBeta:
    """q(l, v) = N(l | mu, sigma^2) Beta(v | alpha, beta).

    mu, sigma in metres (geometric change l); alpha, beta > 0 (consistency v).
    """

    mu: float
    sigma2: float
    alpha: float
    beta: float

    @property
    def sigma(self) -> float:
        """Standard deviation of l, metres."""
        return math.sqrt(self.sigma2)

    @property
    def expected_v(self) -> float:
        """E[v] = alpha / (alpha + beta), the consistency score in (0, 1)."""
        return self.alpha / (self.alpha + self.beta)


@dataclass(frozen=True)
class UpdateResult:
    """An updated state and the quantities that produced it."""

    state: GaussBeta
    C1: float
    """Normalised inlier weight."""
    k: float
    """Semantic weight used."""
    inlier: bool
    """Whether the measurement was classified as an inlier (C1 >= C2 at k = 0)."""
    delta: float
    """The Delta used, metres."""


COUNT_FLOOR = 1e-3
"""Smallest alpha or beta after an update (E[v] stays within 4e-5 of 0 and 1 with cap 25)."""
_F_EPS = 1e-9


def _log_weights(
    state: GaussBeta, delta: float, s: int, k: float, tau: float, delta_max: float
) -> tuple[float, float]:
    a, b = state.alpha, state.beta
    log_b0 = float(betaln(a, b))
    log_eta1 = float(betaln(a + k * s + 1.0, b + k * (1 - s))) - log_b0
    log_eta2 = float(betaln(a + k * s, b + k * (1 - s) + 1.0)) - log_b0
    var = tau * tau + state.sigma2
    log_normal = -0.5 * math.log(2.0 * math.pi * var) - 0.5 * (delta - state.mu) ** 2 / var
    log_uniform = -math.log(2.0 * delta_max)
    return log_eta1 + log_normal, log_eta2 + log_uniform


def _normalise(log_c1: float, log_c2: float) -> tuple[float, float]:
    top = max(log_c1, log_c2)
    c1 = math.exp(log_c1 - top)
    c2 = math.exp(log_c2 - top)
    total = c1 + c2
    return c1 / total, c2 / total


def _check(state: GaussBeta, s: int, tau: float, delta_max: float) -> None:
    if s not in (0, 1):
        raise MapperError(f"stationarity s must be 0 or 1, got {s}")
    if not (tau > 0.0 and delta_max > 0.0):
        raise MapperError(f"tau ({tau}) and delta_max ({delta_max}) must be positive")
    if not (state.sigma2 > 0.0 and state.alpha > 0.0 and state.beta > 0.0):
        raise MapperError(f"state must have sigma2, alpha, beta > 0, got {state}")


def is_inlier(state: GaussBeta, delta: float, tau: float, delta_max: float) -> bool:
    """Classify Delta (metres) as inlier: C1 >= C2 computed with k = 0."""
    log_c1, log_c2 = _log_weights(state, delta, 0, 0.0, tau, delta_max)
    return log_c1 >= log_c2


def choose_k(s: int, inlier: bool, k_semantic: float) -> float:
    """K from the table: likely-dynamic (s=0) 0 / 3, likely-static (s=1) 3 / 0 (in / out)."""
    if s not in (0, 1):
        raise MapperError(f"stationarity s must be 0 or 1, got {s}")
    applies = (s == 1) == inlier
    return k_semantic if applies else 0.0


def update(
    state: GaussBeta,
    delta: float,
    s: int,
    k: float,
    tau: float,
    delta_max: float,
    cap: float,
) -> GaussBeta:
    """One POCD update with a given k (exactly docs/math.md), then the counter cap.

    delta: measured average TSDF difference, metres; s: stationarity (1 likely-static);
    k: semantic weight; tau: spread of Delta, metres; delta_max: half-width of U, metres;
    cap: largest allowed max(alpha', beta').
    """
    _check(state, s, tau, delta_max)
    mu, sigma2, a, b = state.mu, state.sigma2, state.alpha, state.beta
    gamma2 = 1.0 / (1.0 / sigma2 + 1.0 / (tau * tau))
    m = gamma2 * (mu / sigma2 + delta / (tau * tau))
    C1, C2 = _normalise(*_log_weights(state, delta, s, k, tau, delta_max))
    mu_new = C1 * m + C2 * mu
    sigma2_new = C1 * (m * m + gamma2) + C2 * (mu * mu + sigma2) - mu_new * mu_new
    sigma2_new = max(sigma2_new, 1e-300)

    n = a + b + k + 1.0
    aks = a + k * s
    f = C1 * (aks + 1.0) / n + C2 * aks / n
    e = C1 * (aks + 2.0) * (aks + 1.0) / (n * (n + 1.0)) + C2 * (aks + 1.0) * aks / (n * (n + 1.0))
    var = e - f * f
    if not (var > 0.0 and 0.0 < f < 1.0):
        # the smaller count has shrunk until f or the variance rounds to 0 or 1 (a wall
        # seen a few hundred times with k = 3): fall back to the same mean with the
        # variance of Beta(n f, n (1 - f))
        f = min(max(f, _F_EPS), 1.0 - _F_EPS)
        var = f * (1.0 - f) / (n + 1.0)
    alpha_new = f * (f * (1.0 - f) - var) / var
    beta_new = alpha_new * (1.0 - f) / f
    top = max(alpha_new, beta_new)
    if top > cap:
        alpha_new /= top / cap
        beta_new /= top / cap
    # without a floor the smaller count decays geometrically under repeated k = 3 updates
    # and underflows within minutes at 5 Hz; the floor keeps E[v] within (0, 1)
    alpha_new = max(alpha_new, COUNT_FLOOR)
    beta_new = max(beta_new, COUNT_FLOOR)
    return GaussBeta(mu=mu_new, sigma2=sigma2_new, alpha=alpha_new, beta=beta_new)


def inlier_weight(
    state: GaussBeta, delta: float, s: int, k: float, tau: float, delta_max: float
) -> float:
    """Normalised inlier weight C1 of the update with the given k (C2 = 1 - C1)."""
    _check(state, s, tau, delta_max)
    return _normalise(*_log_weights(state, delta, s, k, tau, delta_max))[0]


def measurement_update(
    state: GaussBeta, delta: float, s: int, settings: MapperSettings
) -> UpdateResult:
    """Classify Delta (k = 0 test), pick k from the table, and update with it.

    delta: metres; s: stationarity (1 likely-static); settings: its ``tau``,
    ``delta_max``, ``counter_cap`` and ``k_semantic`` are used.
    """
    return _classified_update(state, delta, s, settings.tau, settings)


def _classified_update(
    state: GaussBeta, delta: float, s: int, tau: float, settings: MapperSettings
) -> UpdateResult:
    delta_max = settings.delta_max
    _check(state, s, tau, delta_max)
    inlier = is_inlier(state, delta, tau, delta_max)
    k = choose_k(s, inlier, settings.k_semantic)
    new_state = update(state, delta, s, k, tau, delta_max, settings.counter_cap)
    C1 = inlier_weight(state, delta, s, k, tau, delta_max)
    return UpdateResult(state=new_state, C1=C1, k=k, inlier=inlier, delta=delta)


def forced_outlier(state: GaussBeta, settings: MapperSettings) -> UpdateResult:
    """Update of an object that should have been seen but was not associated.

    POCD's released code: Delta = 100, tau = 1e-5, s := 0 (``settings.forced_delta``,
    ``forced_tau``; its ``delta_max``, ``counter_cap`` and ``k_semantic`` as for a
    measurement). It is an outlier by the rule above, so k is the likely-dynamic outlier
    weight (3): E[v] falls and mu, sigma stay.
    """
    return _classified_update(state, settings.forced_delta, 0, settings.forced_tau, settings)
