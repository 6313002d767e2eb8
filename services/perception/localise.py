"""SE(2) point-to-plane ICP of a frame's likely-static points on the static map.

Model: the source points ``s_i`` (base frame, 2D) are placed in the world by the pose
``T = (x, y, theta)``: ``p_i = R(theta) s_i + t``. Each is matched to its nearest map
cell ``q_i`` (k-d tree, at most ``max_correspondence`` away) with normal ``n_i``; the
residual is ``r_i = n_i . (p_i - q_i)``. A Gauss-Newton step on the robust cost
``sum_i rho(r_i)`` (Huber weights; matches beyond ``outlier_sigmas`` robust sigmas,
sigma = 1.4826 median |r| but at least ``huber``, dropped: e.g. a moved object's points;
so the prediction must lie within about that gate, as one frame of odometry does; when
it does not, :func:`localise` retries coarse-to-fine)
perturbs the pose about the robot's centre:
``p_i' = R(dtheta) (p_i - t) + t + dt``, whose Jacobian row is
``a_i = [n_x, n_y, n_i . J (p_i - t)]`` with ``J = [[0, -1], [1, 0]]``.

Odometry prior: the step also minimises ``(xi - xi_0)^T P^-1 (xi - xi_0)`` over the pose
``xi`` relative to the prediction ``xi_0``, ``P = diag(prior_translation^2 (x2),
prior_rotation^2)``, with the matches weighted by ``1 / point_sigma^2``: directions the
matches pin down weakly stay near the prediction instead of following noise.

Degeneracy: the information ``H = sum w_i a_i a_i^T`` (rotation column scaled by
``1 / lever_arm``) is split into eigen-directions; a direction whose eigenvalue per unit
weight is below ``degeneracy_threshold`` is unobservable (e.g. along a corridor whose
end is out of range): the prior keeps the prediction there and the result says
``"partially_constrained"``. If no direction is observable the registration fails with
reason ``"degenerate"``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from services.foundation.arrays import FloatArray
from services.foundation.se2 import Pose2, wrap_angle
from services.perception.config import IcpSettings
from services.perception.static_map import StaticMap, line_normals

REASONS = (
    "registered",
    "partially_constrained",
    "map_empty",
    "too_few_points",
    "too_few_matches",
    "poor_overlap",
    "degenerate",
    "implausible_correction",
)
"""Every ``IcpResult.reason``; the first two mean the registration was accepted."""


@dataclass(frozen=True)
class IcpResult:
    """Outcome of one registration.

    pose: refined ``T_world_base`` if ``ok``, else the initial guess; reason: one of
    :data:`REASONS`; n_source: source points; n_matches: inlier matches at the last
    iteration; overlap: ``n_matches / n_source``; rms: root mean square point-to-plane
    residual of the inliers, m; constrained: observable directions (0..3); min_information:
    smallest eigenvalue of the information per unit weight (1); iterations: done;
    coarse: see below.
    """

    pose: Pose2
    ok: bool
    reason: str
    n_source: int
    n_matches: int = 0
    overlap: float = 0.0
    rms: float = 0.0
    constrained: int = 0
    min_information: float = 0.0
    iterations: int = 0
    coarse: bool = False
    """the result is a fine registration started from a coarse one (:func:`localise`)"""


def _median(a: FloatArray) -> float:
    """``np.median`` of a non-empty 1-D array (the same value), without its overhead."""
    n = len(a)
    k = n // 2
    part = np.partition(a, [k, n - 1] if n % 2 else [k - 1, k, n - 1])
    if np.isnan(part[-1]):
        return math.nan
    return float(part[k] if n % 2 else (part[k - 1] + part[k]) / 2.0)


def _rms(r: FloatArray) -> float:
    """Root mean square of the residuals (N,) > 0, m."""
    return float(np.sqrt(np.mean(r**2)))


def register(
    source_xy: FloatArray,
    initial: Pose2,
    static_map: StaticMap,
    settings: IcpSettings,
    start: Pose2 | None = None,
) -> IcpResult:
    """Refine ``initial`` (``T_world_base``) so that ``source_xy`` lies on the map.

    Args:
        source_xy: float64 (N,2) likely-static points in the base frame, m (e.g. cell
            means of the frame's points).
        initial: the prediction (correction composed with odometry): the prior's centre,
            the pose the step gates are measured from, and the pose of a failed result.
        static_map: the map so far (its tree and normals).
        settings: ICP parameters.
        start: where the iterations start (default ``initial``), e.g. a coarse result.

    Returns:
        The result; never raises on degenerate input (it says why in ``reason``).
    """
    s = settings
    n_source = len(source_xy)
    tree = static_map.tree
    if tree is None or len(static_map) == 0:
        return IcpResult(initial, False, "map_empty", n_source)
    if n_source < s.min_matches:
        return IcpResult(initial, False, "too_few_points", n_source)
    q_all = static_map.points
    n_all = static_map.normals
    usable = static_map.has_normal
    if s.max_normal_angle < math.pi / 2:
        src_normals, src_ok = line_normals(
            source_xy, static_map.settings.normal_radius, static_map.settings.max_flatness
        )
    else:
        src_normals, src_ok = np.zeros_like(source_xy), np.ones(n_source, dtype=bool)
    cos_max = math.cos(s.max_normal_angle)
    first = initial if start is None else start
    x, y, th = first.x, first.y, first.theta
    L = s.lever_arm
    sp2 = s.point_sigma**2
    prior = np.diag(
        [s.prior_translation**-2, s.prior_translation**-2, (L * s.prior_rotation) ** -2]
    )
    n_in = 0
    r = np.zeros(0)
    constrained = 0
    min_info = 0.0
    it = 0
    for it in range(1, s.max_iterations + 1):
        c, sn = math.cos(th), math.sin(th)
        R_T = np.array([[c, sn], [-sn, c]])
        rel = source_xy @ R_T  # R s, (N,2)
        p = rel + np.array([x, y])
        dist, idx = tree.query(p, distance_upper_bound=s.max_correspondence)
        m = np.isfinite(dist) & src_ok
        m[m] &= usable[idx[m]]
        if s.max_normal_angle < math.pi / 2:
            # normals turn with the pose: compare in the world frame
            n_src = src_normals[m] @ R_T
            m[m] &= np.abs(np.einsum("ij,ij->i", n_src, n_all[idx[m]])) >= cos_max
        n_m = int(m.sum())
        if n_m < s.min_matches:
            return IcpResult(initial, False, "too_few_matches", n_source, n_m, iterations=it)
        match = idx[m]
        nrm = n_all[match]
        r = np.einsum("ij,ij->i", nrm, p[m] - q_all[match])
        absr = np.abs(r)
        sigma = max(1.4826 * _median(absr), s.huber)
        inl = absr <= s.outlier_sigmas * sigma
        n_in = int(inl.sum())
        if n_in < s.min_matches:
            return IcpResult(initial, False, "too_few_matches", n_source, n_in, iterations=it)
        r = r[inl]
        nrm = nrm[inl]
        lever = rel[m][inl]
        a = np.empty((n_in, 3))
        a[:, :2] = nrm
        a[:, 2] = (nrm[:, 1] * lever[:, 0] - nrm[:, 0] * lever[:, 1]) / L  # n . J (p - t)
        absr = absr[inl]
        w = np.where(absr <= s.huber, 1.0, s.huber / np.maximum(absr, 1e-12))
        aw = a * w[:, None]
        H = aw.T @ a
        g = aw.T @ r
        lam = np.linalg.eigvalsh(H)
        info = lam / float(w.sum())
        keep = info > s.degeneracy_threshold
        constrained = int(keep.sum())
        min_info = float(info[0])
        if constrained == 0:
            return IcpResult(
                initial,
                False,
                "degenerate",
                n_source,
                n_in,
                n_in / n_source,
                _rms(r),
                0,
                min_info,
                it,
            )
        # Gauss-Newton on matches plus the odometry prior, in (x, y, L theta)
        e = np.array([x - initial.x, y - initial.y, L * wrap_angle(th - initial.theta)])
        delta = -np.linalg.solve(H / sp2 + prior, g / sp2 + prior @ e)
        dx, dy, dth = float(delta[0]), float(delta[1]), float(delta[2]) / L
        # rotate about the robot centre: p' = R(dth) (p - t) + t + d
        x, y, th = x + dx, y + dy, wrap_angle(th + dth)
        if math.hypot(dx, dy) < s.tolerance and abs(dth) < s.tolerance:
            break
    pose = Pose2(x, y, th)
    rms = _rms(r)  # of the last iteration's inliers
    overlap = n_in / n_source
    base = IcpResult(initial, False, "", n_source, n_in, overlap, rms, constrained, min_info, it)
    if overlap < s.min_overlap:
        return replace(base, reason="poor_overlap")
    step = initial.inverse() @ pose
    if math.hypot(step.x, step.y) > s.max_translation_step or abs(step.theta) > s.max_rotation_step:
        return replace(base, reason="implausible_correction")
    reason = "registered" if constrained == 3 else "partially_constrained"
    return replace(base, pose=pose, ok=True, reason=reason)


_RETRY = frozenset({"too_few_matches", "poor_overlap"})


def localise(
    source_xy: FloatArray, prediction: Pose2, static_map: StaticMap, settings: IcpSettings
) -> IcpResult:
    """Register from ``prediction``, retrying coarse-to-fine when too few points match.

    :func:`register` from ``prediction``; if too few points match there (a prediction
    off by more than ``max_correspondence`` at the range of most points, e.g. 4 deg of
    heading moves points 3-8 m away by 0.2-0.6 m), a coarse registration with matches up
    to ``coarse_correspondence`` and, if that one is accepted, a fine one started from
    its pose (prior and gates still about ``prediction``). The first result is returned
    when the retry fails too.
    """
    first = register(source_xy, prediction, static_map, settings)
    if (
        first.ok
        or first.reason not in _RETRY
        or (settings.coarse_correspondence <= settings.max_correspondence)
    ):
        return first
    wide = settings.model_copy(update={"max_correspondence": settings.coarse_correspondence})
    coarse = register(source_xy, prediction, static_map, wide)
    if not coarse.ok:
        return first
    fine = register(source_xy, prediction, static_map, settings, start=coarse.pose)
    return replace(fine, coarse=True) if fine.ok else first
