"""SE(2) ICP on synthetic maps: recovery, degeneracy, fallbacks, outliers; the static map."""

from __future__ import annotations

import math

import numpy as np
import pytest

from services.foundation.se2 import Pose2
from services.perception.config import IcpSettings, StaticMapSettings
from services.perception.localise import _median, localise, register
from services.perception.static_map import StaticMap, line_normals

ICP = IcpSettings()


def segment(a: tuple[float, float], b: tuple[float, float], step: float = 0.02) -> np.ndarray:
    n = int(math.hypot(b[0] - a[0], b[1] - a[1]) / step) + 1
    t = np.linspace(0.0, 1.0, n).reshape(n, 1)
    pa, pb = np.asarray(a, np.float64), np.asarray(b, np.float64)
    return pa + t * (pb - pa)


ROOM = np.concatenate(
    [
        segment((3.0, -2.0), (3.0, 2.0)),  # front wall
        segment((-1.0, 2.0), (3.0, 2.0)),  # left wall
        segment((-1.0, -2.0), (3.0, -2.0)),  # right wall
        segment((1.0, -0.6), (1.0, -1.2)),
    ]
)  # a box face
CORRIDOR = np.concatenate([segment((-1.0, 1.5), (6.0, 1.5)), segment((-1.0, -1.5), (6.0, -1.5))])


def make_map(points: np.ndarray) -> StaticMap:
    m = StaticMap(StaticMapSettings())
    m.insert(points, 0)
    return m


def source_of(points: np.ndarray, truth: Pose2, seed: int = 0, sigma: float = 0.003) -> np.ndarray:
    """The world points in the base frame of ``truth``, with noise, thinned like a frame."""
    rng = np.random.default_rng(seed)
    base = truth.inverse().apply(points[::3])
    return base + rng.normal(0.0, sigma, base.shape)


TRUTH = Pose2(0.5, 0.1, 0.05)


def test_recovers_the_pose_from_an_offset_guess() -> None:
    m = make_map(ROOM)
    guess = Pose2(TRUTH.x + 0.08, TRUTH.y - 0.06, TRUTH.theta + 0.04)
    r = register(source_of(ROOM, TRUTH), guess, m, ICP)
    assert r.ok and r.reason == "registered" and r.constrained == 3
    assert abs(r.pose.x - TRUTH.x) < 0.003 and abs(r.pose.y - TRUTH.y) < 0.003
    assert abs(r.pose.theta - TRUTH.theta) < 0.002
    assert r.overlap > 0.9 and r.rms < 0.01


def test_corridor_corrects_across_but_keeps_the_prediction_along() -> None:
    m = make_map(CORRIDOR)
    guess = Pose2(TRUTH.x + 0.15, TRUTH.y + 0.05, TRUTH.theta - 0.02)
    r = register(source_of(CORRIDOR, TRUTH), guess, m, ICP)
    assert r.ok and r.reason == "partially_constrained" and r.constrained == 2
    assert abs(r.pose.y - TRUTH.y) < 0.005 and abs(r.pose.theta - TRUTH.theta) < 0.002
    assert abs(r.pose.x - guess.x) < 0.002  # nothing observes x: the prediction stands


def test_a_moved_part_of_the_scene_is_rejected_as_outliers() -> None:
    m = make_map(ROOM)
    moved = ROOM.copy()
    box = moved[:, 0] == 1.0
    moved[box, 0] += 0.12  # the box face moved 12 cm away
    guess = Pose2(TRUTH.x + 0.03, TRUTH.y - 0.03, TRUTH.theta)
    r = register(source_of(moved, TRUTH), guess, m, ICP)
    assert r.ok
    assert math.hypot(r.pose.x - TRUTH.x, r.pose.y - TRUTH.y) < 0.004


@pytest.mark.parametrize(
    ("case", "reason"),
    [
        ("empty", "map_empty"),
        ("few", "too_few_points"),
        ("far", "too_few_matches"),
        ("jump", "implausible_correction"),
    ],
)
def test_fallbacks_keep_the_prediction_and_say_why(case: str, reason: str) -> None:
    settings = ICP
    m = make_map(ROOM)
    src = source_of(ROOM, TRUTH)
    guess = TRUTH
    if case == "empty":
        m = StaticMap(StaticMapSettings())
    elif case == "few":
        src = src[:10]
    elif case == "far":
        guess = Pose2(TRUTH.x + 20.0, TRUTH.y + 20.0, TRUTH.theta)
    else:
        settings = IcpSettings(max_translation_step=0.02)
        guess = Pose2(TRUTH.x + 0.04, TRUTH.y, TRUTH.theta)
    r = register(src, guess, m, settings)
    assert not r.ok and r.reason == reason
    assert r.pose == guess


HALL = np.concatenate([segment((-1.0, 2.5), (12.0, 2.5)), segment((-1.0, -2.5), (12.0, -2.5))])
"""Two long walls; the camera sees them 0.5-9 m ahead and no wall across (end out of range)."""


def seen_from(points: np.ndarray, pose: Pose2) -> np.ndarray:
    b = pose.inverse().apply(points)
    keep = (b[:, 0] > 0.5) & (np.hypot(b[:, 0], b[:, 1]) < 9.0)
    return points[keep & (np.abs(np.arctan2(b[:, 1], b[:, 0])) < 0.7)]


def test_a_heading_error_beyond_the_match_gate_is_recovered_coarse_to_fine() -> None:
    m = make_map(HALL)
    src = source_of(seen_from(HALL, TRUTH), TRUTH)
    guess = Pose2(TRUTH.x, TRUTH.y, TRUTH.theta + 0.08)  # 4.6 deg: far points 0.3-0.7 m off
    plain = register(src, guess, m, ICP)
    assert not plain.ok and plain.reason == "too_few_matches"
    r = localise(src, guess, m, ICP)
    assert r.ok and r.coarse and r.reason == "partially_constrained"
    assert abs(r.pose.y - TRUTH.y) < 0.004 and abs(r.pose.theta - TRUTH.theta) < 0.001
    assert abs(r.pose.x - guess.x) < 0.002  # along the walls the prediction stands
    # the retry is off when its gate is no wider, and never runs on an accepted result
    off = localise(src, guess, m, ICP.model_copy(update={"coarse_correspondence": 0.25}))
    assert off == plain
    near = Pose2(TRUTH.x, TRUTH.y, TRUTH.theta + 0.02)
    assert localise(src, near, m, ICP) == register(src, near, m, ICP)


def test_unmapped_points_are_those_beyond_the_margin_of_every_cell() -> None:
    m = make_map(segment((0.0, 0.0), (2.0, 0.0)))
    pts = np.array([[1.0, 0.3], [1.0, 0.6], [2.4, 0.0], [2.7, 0.0], [-1.0, -1.0]])
    np.testing.assert_array_equal(m.unmapped(pts, 0.5), [False, True, False, True, True])
    assert StaticMap(StaticMapSettings()).unmapped(pts, 0.5).all()


def test_static_map_normals_are_perpendicular_to_lines_and_absent_at_corners() -> None:
    m = make_map(np.concatenate([segment((0.0, 0.0), (2.0, 0.0)), segment((2.0, 0.0), (2.0, 2.0))]))
    p, n, ok = m.points, m.normals, m.has_normal
    along_x = (p[:, 0] < 1.7) & (p[:, 0] > 0.3)
    along_y = (p[:, 1] > 0.3) & (p[:, 1] < 1.7)
    assert ok[along_x].all() and ok[along_y].all()
    np.testing.assert_allclose(np.abs(n[along_x, 1]), 1.0, atol=1e-3)
    np.testing.assert_allclose(np.abs(n[along_y, 0]), 1.0, atol=1e-3)
    corner = np.hypot(p[:, 0] - 2.0, p[:, 1]) < 0.06
    assert corner.any() and not ok[corner].any()


def test_static_map_cells_average_and_stay_bounded() -> None:
    m = StaticMap(StaticMapSettings(cell_size=0.1, max_cells=100, max_weight=3))
    m.insert(np.array([[0.01, 0.01], [0.03, 0.05]]), 0)
    assert len(m) == 1
    np.testing.assert_allclose(m.points[0], [0.02, 0.03])
    expected, w = 0.02, 1
    for k in range(1, 6):  # a running mean over at most max_weight frames
        m.insert(np.array([[0.09, 0.09]]), k)
        expected = (expected * w + 0.09) / (w + 1)
        w = min(w + 1, 3)
    assert m.points[0, 0] == pytest.approx(expected)
    assert expected > 0.08  # an uncapped mean would be at 0.078

    def row(x0: float, n: int) -> np.ndarray:  # n points, one per 0.1 m cell
        return np.stack([x0 + 0.1 * np.arange(n), np.full(n, 0.05)], axis=1)

    m.insert(row(10.05, 100), 10)  # 100 new cells
    assert len(m) == 100 and m.points[:, 0].min() > 10.0  # the oldest cell went first
    m.insert(row(20.05, 50), 11)  # 50 more
    assert len(m) == 100
    assert (m.points[:, 0] > 20.0).sum() == 50  # all of the newest are kept


def test_median_equals_numpy() -> None:
    rng = np.random.default_rng(6)
    for n in (1, 2, 3, 10, 11, 400, 401):
        a = np.abs(rng.standard_normal(n))
        assert _median(a) == float(np.median(a))
        a[:2] = 0.5  # ties
        assert _median(a) == float(np.median(a))
    a[7] = np.nan
    with np.errstate(invalid="ignore"):
        assert np.isnan(_median(a)) and np.isnan(np.median(a))


def _normals_reference(
    xy: np.ndarray, radius: float, max_flatness: float
) -> tuple[np.ndarray, np.ndarray]:
    """line_normals in its plain (N,k,2) form."""
    from scipy.spatial import cKDTree

    k = min(9, len(xy))
    dist, idx = cKDTree(xy).query(xy, k=k, distance_upper_bound=radius)
    dist, idx = dist.reshape(len(xy), k), idx.reshape(len(xy), k)
    ok = np.isfinite(dist)
    n = ok.sum(axis=1)
    pts = xy[np.where(ok, idx, 0)]
    w = ok[..., None]
    mean = (pts * w).sum(axis=1) / n[:, None]
    d = (pts - mean[:, None, :]) * w
    cxx = (d[..., 0] ** 2).sum(axis=1)
    cyy = (d[..., 1] ** 2).sum(axis=1)
    cxy = (d[..., 0] * d[..., 1]).sum(axis=1)
    half_tr = 0.5 * (cxx + cyy)
    disc = np.sqrt(np.maximum(0.25 * (cxx - cyy) ** 2 + cxy**2, 0.0))
    lam_max, lam_min = half_tr + disc, half_tr - disc
    angle = 0.5 * np.arctan2(2.0 * cxy, cxx - cyy)
    normals = np.stack([-np.sin(angle), np.cos(angle)], axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        flat = np.where(lam_max > 0.0, lam_min / lam_max, 1.0)
    good = (n >= 3) & (flat <= max_flatness)
    return np.where(good[:, None], normals, 0.0), good


def test_line_normals_equal_the_plain_computation_bit_for_bit() -> None:
    rng = np.random.default_rng(7)
    lines = np.concatenate(
        [
            segment((0.0, 0.0), (2.0, 0.0)),  # exact: zero covariances
            segment((-1.0, 1.0), (-1.0, 3.0)),
            segment((1.0, 1.0), (2.5, 2.2)),
        ]
    )
    for xy in (
        lines,
        lines + rng.normal(0.0, 0.01, lines.shape),
        rng.uniform(-1.0, 1.0, (300, 2)),
        lines[:5],
        lines[:1],
    ):
        got, ok = line_normals(xy, 0.16, 0.1)
        ref, ref_ok = _normals_reference(xy, 0.16, 0.1)
        np.testing.assert_array_equal(ok, ref_ok)
        np.testing.assert_array_equal(got, ref)
        np.testing.assert_array_equal(np.signbit(got), np.signbit(ref))  # even zeros' signs
