"""Exported TSDF distances are Euclidean enough for the CBF's |M| <= theta_zero band."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import ndimage

from services.mapper import euclidean as euclidean_module
from services.mapper.config import MapperSettings
from services.mapper.euclidean import euclidean_estimate, euclidean_estimate_scipy
from services.mapper.fusion import TsdfVolume
from tests.mapper.mapper_scene import drawer, orbit_pose, render

V = 0.05  # voxel, m
TRUNC = 0.25  # m


def plane_tsdf(angle_deg: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A face at y = 1.0 (inside for y > 1) as a projective TSDF seen at ``angle_deg``
    from its normal: distances along the ray are 1/cos(angle) too large. Voxels 3-5
    voxels in front carry +truncation, as free-space rays that hit the floor leave them."""
    ny = 40
    y = (np.arange(ny) * V)[None, :, None] * np.ones((6, ny, 4))
    true = 1.0 - y  # positive outside (y < 1)
    proj = np.clip(true / math.cos(math.radians(angle_deg)), -TRUNC, TRUNC)
    proj[:, 14:17, :] = TRUNC  # y = 0.70 .. 0.80: seen only as free space
    weight = np.ones_like(proj)
    weight[:, :5, :] = 0.0  # never observed
    return proj.astype(np.float32), weight.astype(np.float32), true


def test_grazing_view_band_recovers_the_true_distance() -> None:
    proj, weight, true = plane_tsdf(70.0)
    out = euclidean_estimate(proj, weight, V)
    band = (np.abs(true) <= 0.2) & (weight > 0)
    assert np.abs(out[band] - true[band]).max() <= 0.5 * V + 1e-6
    # the CBF band |M| <= 0.15 m: the raw projective field covers about 0.05 m in front
    front = (true > 0) & (true <= 0.15) & (weight > 0)
    assert (np.abs(proj[front]) <= 0.15).mean() < 0.5
    assert (np.abs(out[front]) <= 0.15 + 1e-6).all()


def test_never_grows_keeps_sign_and_leaves_unobserved_alone() -> None:
    proj, weight, _ = plane_tsdf(40.0)
    out = euclidean_estimate(proj, weight, V)
    obs = weight > 0
    assert (np.abs(out[obs]) <= np.abs(proj[obs]) + 1e-7).all()
    assert (np.sign(out[obs & (proj != 0)]) == np.sign(proj[obs & (proj != 0)])).all()
    np.testing.assert_array_equal(out[~obs], proj[~obs])
    assert out.dtype == np.float32 and out.shape == proj.shape


def test_head_on_view_is_unchanged_within_half_a_voxel() -> None:
    proj, weight, true = plane_tsdf(0.0)
    proj = np.clip(true, -TRUNC, TRUNC).astype(np.float32)  # no free-space gap
    out = euclidean_estimate(proj, weight, V)
    obs = weight > 0
    assert np.abs(out[obs] - proj[obs]).max() <= 0.5 * V + 1e-6


def test_nothing_observed() -> None:
    d = np.full((3, 3, 3), TRUNC, np.float32)
    w = np.zeros_like(d)
    np.testing.assert_array_equal(euclidean_estimate(d, w, V), d)


# ---------------------------------------------- bounded EDT == scipy's full-grid EDT
def _byte_equal(a: np.ndarray, b: np.ndarray) -> None:
    """Same dtype, shape and bytes (so also the sign of every zero)."""
    assert a.dtype == b.dtype and a.shape == b.shape
    assert a.tobytes() == b.tobytes(), float(np.max(np.abs(a - b)))


def _random_tsdf(
    rng: np.random.Generator, shape: tuple[int, int, int], voxel: float, trunc: float
) -> tuple[np.ndarray, np.ndarray]:
    """Two noisy spheres clipped at the truncation, a third of the voxels unobserved and
    some exact zeros of both signs."""
    idx = np.indices(shape).astype(np.float64) * voxel
    c1 = np.array(shape) * voxel * 0.3
    c2 = np.array(shape) * voxel * 0.7
    r1 = np.linalg.norm(idx - c1[:, None, None, None], axis=0) - 0.2
    r2 = np.linalg.norm(idx - c2[:, None, None, None], axis=0) - 0.15
    d = np.minimum(r1, r2) * rng.uniform(1.0, 2.5, shape) + rng.normal(0.0, 0.3 * voxel, shape)
    d = np.clip(d, -trunc, trunc).astype(np.float32)
    d[rng.random(shape) < 0.01] = 0.0
    d[rng.random(shape) < 0.01] = -0.0
    w = (rng.random(shape) > 0.33).astype(np.float32) * rng.integers(1, 64, shape)
    return d, w.astype(np.float32)


@pytest.mark.parametrize(
    ("voxel", "trunc"), [(0.05, 0.25), (0.05, 0.4), (0.04, 0.2), (0.1, 0.3), (0.02, 0.16)]
)
def test_bounded_edt_equals_scipy_full_edt(voxel: float, trunc: float) -> None:
    rng = np.random.default_rng(int(voxel * 1000 + trunc * 100))
    for shape in [(20, 17, 23), (40, 6, 9), (1, 12, 12), (7, 1, 30), (3, 3, 3)]:
        d, w = _random_tsdf(rng, shape, voxel, trunc)
        _byte_equal(euclidean_estimate(d, w, voxel), euclidean_estimate_scipy(d, w, voxel))


def test_bounded_edt_equals_scipy_on_fused_objects() -> None:
    """Real TSDFs: a drawer seen from around it, and the plane fixtures."""
    cfg = MapperSettings()
    box = drawer()
    tsdf = TsdfVolume(cfg.tsdf)
    for i in range(8):
        frame = render([box], orbit_pose(i), seed=i)
        pts = frame.segments[0].points.astype(np.float64)
        tsdf.ensure_contains(pts.min(0) - cfg.grid_padding, pts.max(0) + cfg.grid_padding)
        tsdf.integrate(frame, 1, 3.0)
        for dist, wgt in (tsdf.layer(False), tsdf.layer(True)):
            _byte_equal(
                euclidean_estimate(dist, wgt, cfg.voxel_size),
                euclidean_estimate_scipy(dist, wgt, cfg.voxel_size),
            )
    for angle in (0.0, 40.0, 70.0, 85.0):
        proj, weight, _ = plane_tsdf(angle)
        _byte_equal(euclidean_estimate(proj, weight, V), euclidean_estimate_scipy(proj, weight, V))


def test_default_geometry_takes_the_bounded_path(monkeypatch: pytest.MonkeyPatch) -> None:
    """With 5 cm voxels and |d| up to the truncation the scipy EDT is not used at all: the
    fallback ``euclidean_estimate`` would call (``_clamp_by_scipy_edt``) refuses, and the
    bounded EDT runs once."""
    proj, weight, _ = plane_tsdf(70.0)
    expected = euclidean_estimate_scipy(proj, weight, V)
    bounded = euclidean_module._bounded_sq_edt
    calls: list[int] = []

    def refuse(*args: object) -> np.ndarray:
        raise AssertionError("fell back to scipy's EDT")

    def spy(surface: np.ndarray, radius: int) -> np.ndarray:
        calls.append(radius)
        return bounded(surface, radius)

    monkeypatch.setattr(euclidean_module, "_clamp_by_scipy_edt", refuse)
    monkeypatch.setattr(ndimage, "distance_transform_edt", refuse)
    monkeypatch.setattr(euclidean_module, "_bounded_sq_edt", spy)
    _byte_equal(euclidean_estimate(proj, weight, V), expected)
    assert calls == [math.ceil(TRUNC / V - 0.5)]  # radius 5: every |d| up to 0.25 m


def test_the_fallback_is_the_scipy_path(monkeypatch: pytest.MonkeyPatch) -> None:
    """The counterpart: beyond the table's radius the bounded EDT is not used."""
    rng = np.random.default_rng(4)
    d, w = _random_tsdf(rng, (16, 16, 16), V, 1.5)

    def refuse(*args: object) -> np.ndarray:
        raise AssertionError("used the bounded EDT beyond its radius")

    monkeypatch.setattr(euclidean_module, "_bounded_sq_edt", refuse)
    _byte_equal(euclidean_estimate(d, w, V), euclidean_estimate_scipy(d, w, V))


def test_distances_beyond_the_table_fall_back_to_scipy() -> None:
    """|d| of 30 voxels: the bounded EDT's uint8 range is exceeded; scipy's result."""
    rng = np.random.default_rng(3)
    d, w = _random_tsdf(rng, (30, 30, 30), V, 1.5)
    assert np.abs(d[w > 0]).max() > 12 * V
    _byte_equal(euclidean_estimate(d, w, V), euclidean_estimate_scipy(d, w, V))


@pytest.mark.parametrize("radius", [0, 1, 3, 6, 11])
def test_bounded_squared_edt_is_exact_within_its_radius(radius: int) -> None:
    rng = np.random.default_rng(radius)
    surface = rng.random((25, 19, 31)) < 0.004
    surface[3, 4, 5] = True
    got = euclidean_module._bounded_sq_edt(surface, radius).astype(np.int64)
    full = ndimage.distance_transform_edt(~surface, return_indices=True)[1]
    exact = np.sum((full - np.indices(surface.shape)) ** 2, axis=0)
    near = exact <= radius * radius
    np.testing.assert_array_equal(got[near], exact[near])
    assert (got[~near] == radius * radius + 1).all()
