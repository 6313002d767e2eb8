"""The robot's motion: clipped single-integrator steps that stop at contact, and odometry.

World frame x, y on the floor (m), heading counter-clockwise from +x (rad). Pure of
PyBullet: the clearance of the robot disk comes in as a function of its centre.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from services.foundation.se2 import Pose2, wrap_angle
from services.simulator.config import OdometrySettings, VelocityLimits

BISECT_ITERS = 40
"""Halvings of a blocked motion segment (1 m / 2^40 ~ 1e-12 m)."""


def clip_command(
    cmd: tuple[float, float, float], limits: VelocityLimits
) -> tuple[float, float, float]:
    """``(vx, vy, omega)`` (m/s, m/s, rad/s, world frame) clipped to the velocity limits."""
    vx = min(max(cmd[0], -limits.vx_max), limits.vx_max)
    vy = min(max(cmd[1], -limits.vy_max), limits.vy_max)
    omega = min(max(cmd[2], -limits.omega_max), limits.omega_max)
    return vx, vy, omega


def move_until_contact(
    pose: Pose2, dx: float, dy: float, radius: float, clearance: Callable[[float, float], float]
) -> tuple[Pose2, bool]:
    """Translate ``pose`` by (dx, dy) (m, world frame), stopping at contact.

    Args:
        pose: the robot's pose before the motion; its heading is kept.
        dx: translation along world x, m.
        dy: translation along world y, m.
        radius: the robot disk's radius, m (sets the sub-step length).
        clearance: clearance (m) of the robot disk centred at (x, y); < 0 = overlap.

    Returns:
        The new pose and whether the motion was blocked. A motion that would deepen an
        overlap is cut at the contact point (found by bisection); motion that does not
        deepen an existing overlap is allowed.
    """
    x0, y0 = pose.x, pose.y
    c0 = clearance(x0, y0)
    length = math.hypot(dx, dy)
    if length == 0.0:
        return pose, False
    # sub-steps no longer than a quarter radius so that no thin wall can be skipped
    n = max(1, math.ceil(length / (0.25 * radius)))
    prev_s = 0.0
    prev_c = c0
    for k in range(1, n + 1):
        s = k / n
        c = clearance(x0 + s * dx, y0 + s * dy)
        if c < 0.0 and c < prev_c:
            if prev_c >= 0.0:
                lo, hi = prev_s, s  # lo: no overlap, hi: overlap
                for _ in range(BISECT_ITERS):
                    mid = 0.5 * (lo + hi)
                    if clearance(x0 + mid * dx, y0 + mid * dy) >= 0.0:
                        lo = mid
                    else:
                        hi = mid
                prev_s = lo
            return Pose2(x0 + prev_s * dx, y0 + prev_s * dy, pose.theta), True
        prev_s, prev_c = s, c
    return Pose2(x0 + dx, y0 + dy, pose.theta), False


class Odometry:
    """Noisy dead reckoning of the base, plus a per-step reading error.

    The true base-frame displacement of each step is corrupted (multiplicative and
    additive Gaussian noise, ``settings.*_sigma``) and integrated; the reading adds a fresh
    error every step (``reading_sigma_*``, not integrated). Each stream has its own numpy
    generator, and the drift draws six numbers every step, so the streams stay aligned.
    """

    def __init__(
        self,
        start: Pose2,
        settings: OdometrySettings,
        rng_drift: np.random.Generator,
        rng_reading: np.random.Generator,
    ) -> None:
        self._odom = start
        self._settings = settings
        self._rng_drift = rng_drift
        self._rng_reading = rng_reading
        self._reading_error = (0.0, 0.0, 0.0)

    def advance(self, old: Pose2, new: Pose2, dt: float) -> None:
        """Integrate the step from the true pose ``old`` to ``new`` over ``dt`` (s)."""
        o = self._settings
        c, s = math.cos(old.theta), math.sin(old.theta)
        ddx, ddy = new.x - old.x, new.y - old.y
        d = np.array([c * ddx + s * ddy, -s * ddx + c * ddy, wrap_angle(new.theta - old.theta)])
        draws = self._rng_drift.standard_normal(6)  # always drawn: keeps the stream aligned
        if d.any():
            mult = np.array([o.trans_mult_sigma, o.trans_mult_sigma, o.rot_mult_sigma])
            sigma_add = np.array([o.trans_add_sigma, o.trans_add_sigma, o.rot_add_sigma])
            add = sigma_add * math.sqrt(dt)
            d_noisy = d * (1.0 + mult * draws[:3]) + add * draws[3:]
            self._odom = self._odom @ Pose2(float(d_noisy[0]), float(d_noisy[1]), float(d_noisy[2]))
        if o.reading_sigma_xy > 0.0 or o.reading_sigma_theta > 0.0:
            e = self._rng_reading.standard_normal(3)
            self._reading_error = (
                o.reading_sigma_xy * float(e[0]),
                o.reading_sigma_xy * float(e[1]),
                o.reading_sigma_theta * float(e[2]),
            )

    def reading(self) -> Pose2:
        """The odometry pose now (world frame): dead reckoning plus this step's error."""
        ex, ey, et = self._reading_error
        if ex == ey == et == 0.0:
            return self._odom
        return Pose2(self._odom.x + ex, self._odom.y + ey, wrap_angle(self._odom.theta + et))
