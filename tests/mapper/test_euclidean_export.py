"""Exported TSDF distances are Euclidean enough for the CBF's |M| <= theta_zero band."""

from __future__ import annotations

import math

import numpy as np

from services.mapper.tsdf import euclidean_estimate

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
