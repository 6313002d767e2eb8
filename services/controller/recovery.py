"""Recovery from inside an unsafe region (h < 0 at the current pose): back out along grad h.

Inside the unsafe region the MPC-CBF has nothing safe to pursue: the DCBF rows then ask h to
*grow* every step, the hard QP is often infeasible, and a slack QP trades the violated rows
against the goal (measured in the pilot evaluation: full speed through the region into the
object). So the controller does not solve for the goal there. It takes one step of ascent on
h instead:

    d = grad h(p_0) / ||grad h(p_0)||,   u = v d  (omega = 0),

with ``v = recovery_speed`` scaled down, if need be, so that u fits the input box. The step
is checked on the barrier itself, not on its linearisation: with ``p_1 = p_0 + dt u``, it is
accepted when

    h(p_1) - h(p_0) >= ASCENT_FRACTION * dt * grad h(p_0) . u   (> 0),

and halved up to ``recovery_backtracks`` times otherwise (a ridge between two objects, a
kink of the grid). So an accepted step never increases the violation. Where the gradient is
shorter than ``recovery_min_gradient`` (the flat inside of an object, where h = -bias) or no
step passes, the command is zero (braking keeps h where it is). The heading is held: the
camera keeps looking at what it was looking at (the object that put the robot inside its
region is usually in view), and the mode lasts only until h >= 0.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from services.controller.barrier import Barrier, evaluate_barrier
from services.controller.config import ControllerSettings
from services.foundation.arrays import FloatArray

ASCENT_FRACTION = 0.1
"""An accepted step gains at least this fraction of the ascent its linearisation predicts."""

SCALE_STEPS = 20
"""`first_step_scale` tries the factors 1 - k / SCALE_STEPS, k = 0..SCALE_STEPS."""

RecoveryKind = Literal["ascent", "flat", "no_ascent"]


@dataclass(frozen=True, eq=False)
class Recovery:
    """One recovery command and what it expects."""

    u: FloatArray
    """Command (3,) world frame: vx, vy (m/s), omega = 0 (rad/s); zero unless 'ascent'."""
    h0: float
    """h at the current position (units of h, < 0 when recovery is called for)."""
    h1: float
    """h at the position one step ahead under u (== h0 when braking)."""
    kind: RecoveryKind
    """'ascent' (a checked step along grad h), 'flat' (gradient unusable: brake),
    'no_ascent' (no step length raised h: brake)."""
    halvings: int
    """How often the step was halved before it passed (or the attempts made, braking)."""


def recovery_command(x: FloatArray, barrier: Barrier, settings: ControllerSettings) -> Recovery:
    """The recovery command at pose x (3,) [x, y, theta] world frame (m, m, rad).

    Raises ControllerError if the barrier answers with a wrong shape or a non-finite value.
    """
    p0 = np.asarray(x, dtype=np.float64)[None, :2]
    h, grad = evaluate_barrier(barrier, p0)
    h0, g = float(h[0]), grad[0]
    norm = float(np.hypot(g[0], g[1]))
    if norm < settings.recovery_min_gradient:
        return Recovery(np.zeros(3), h0, h0, "flat", 0)
    v = settings.recovery_speed * g / norm
    u_max = np.asarray(settings.u_max[:2])
    v = v * min(1.0, float(np.min(u_max / np.maximum(np.abs(v), 1e-300))))
    dt = settings.dt
    for halvings in range(settings.recovery_backtracks + 1):
        h1 = float(evaluate_barrier(barrier, p0 + dt * v[None, :])[0][0])
        if h1 - h0 >= ASCENT_FRACTION * dt * float(g @ v):
            return Recovery(np.array([v[0], v[1], 0.0]), h0, h1, "ascent", halvings)
        v = 0.5 * v
    return Recovery(np.zeros(3), h0, h0, "no_ascent", settings.recovery_backtracks + 1)


def first_step_scale(
    x: FloatArray, u: FloatArray, h0: float, barrier: Barrier, settings: ControllerSettings
) -> tuple[float, float]:
    """The factor on the planned velocity that keeps the first step's DCBF row.

    The factor a in (1, 0.95, ..., 0.05, 0) to apply to the planned
    velocity u[:2] (m/s) at pose x (3,) so that the first step keeps its safety row on the
    barrier itself, not on its linearisation, and h one step ahead under a u.

    The row is h(p_1) >= (1 - gamma_bar) h0 for the CBF controller, h(p_1) >= 0 for the
    state-constraint baseline, with p_1 = x[:2] + dt a u[:2]. The largest passing factor is
    returned; a = 0 (braking) passes whenever h0 >= 0. Raises ControllerError on a bad
    barrier answer.
    """
    factors = np.linspace(1.0, 0.0, SCALE_STEPS + 1)
    p = np.asarray(x, dtype=np.float64)[:2] + settings.dt * factors[:, None] * u[None, :2]
    h1, _ = evaluate_barrier(barrier, p)
    bound = (1.0 - settings.gamma_bar) * h0 if settings.controller == "cbf" else 0.0
    ok = np.flatnonzero(h1 >= bound)
    k = int(ok[0]) if ok.size else factors.size - 1
    return float(factors[k]), float(h1[k])
