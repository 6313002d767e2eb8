"""Per-object TSDF (integration, growth, evaluation, wire layout) and the Delta measure."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from scipy import ndimage
from scipy.spatial import cKDTree

from services.mapper import delta as delta_module
from services.mapper.config import MapperSettings
from services.mapper.delta import measure_delta
from services.mapper.edges import depth_edges, object_depth_edges
from services.mapper.errors import MapperError
from services.mapper.fusion import TsdfVolume
from services.mapper.observation import FrameObservation
from tests.mapper.mapper_scene import Box, drawer, look_at, orbit_pose, render

CFG = MapperSettings()


def _fused(box_frames: int = 6, stationarity: int = 1) -> tuple[TsdfVolume, Box]:
    box = drawer(stationarity=stationarity)
    tsdf = TsdfVolume(CFG.tsdf)
    for i in range(box_frames):
        frame = render([box], orbit_pose(i), seed=i)
        pts = frame.segments[0].points.astype(np.float64)
        tsdf.ensure_contains(pts.min(0) - CFG.grid_padding, pts.max(0) + CFG.grid_padding)
        tsdf.integrate(frame, 1, 3.0)
    return tsdf, box


def test_front_face_distances_are_signed_and_truncated() -> None:
    """Camera straight in front of a box face at x = 1.75: TSDF = 1.75 - x near it."""
    box = drawer()
    T = look_at((0.0, 0.0, 0.4), (2.0, 0.0, 0.4))
    frame = render([box], T, noise_per_metre=0.0, floor=False)
    tsdf = TsdfVolume(CFG.tsdf)
    tsdf.ensure_contains(np.array([1.2, -0.5, 0.0]), np.array([2.6, 0.5, 0.9]))
    assert tsdf.integrate(frame, 1, 3.0) > 0
    xs = np.array([1.55, 1.65, 1.70, 1.75, 1.78, 1.80])
    pts = np.stack([xs, np.full(6, 0.02), np.full(6, 0.41)], axis=1)
    values, observed = tsdf.evaluate(pts)
    assert observed.all()
    np.testing.assert_allclose(values, 1.75 - xs, atol=0.01)
    far, far_obs = tsdf.evaluate(np.array([[1.3, 0.0, 0.4]]))
    assert far_obs[0] and far[0] == pytest.approx(0.25, abs=1e-6)
    # beyond the band behind the surface (0.1 m) inside the box: never observed, weight 0
    for x in (1.95, 2.2):
        ix = np.round((np.array([x, 0.0, 0.4]) - tsdf.origin) / 0.05).astype(int)
        assert tsdf.weight[tuple(ix)] == 0.0
    _, behind_obs = tsdf.evaluate(np.array([[1.95, 0.0, 0.4], [2.2, 0.0, 0.4]]))
    assert not behind_obs.any()


def test_wire_layout_origin_is_voxel_zero_centre() -> None:
    tsdf = TsdfVolume(CFG.tsdf)
    tsdf.ensure_contains(np.array([0.97, -0.02, 0.0]), np.array([1.2, 0.1, 0.3]))
    assert tsdf.distance.dtype == np.float32 and tsdf.weight.dtype == np.float32
    np.testing.assert_allclose(tsdf.origin, [0.95, -0.05, 0.0], atol=1e-12)
    assert tsdf.shape == (6, 4, 7)
    assert np.all(tsdf.weight == 0.0) and np.all(tsdf.distance == np.float32(0.25))


def test_growth_pads_and_keeps_values() -> None:
    tsdf, _ = _fused(3)
    before = tsdf.evaluate(np.array([[1.72, 0.0, 0.4], [1.80, 0.1, 0.5]]))
    shape, count = tsdf.shape, tsdf.observed_count()
    tsdf.ensure_contains(tsdf.origin - 1.0, tsdf.origin + 0.1)
    assert all(n > m for n, m in zip(tsdf.shape, shape, strict=True))
    assert tsdf.observed_count() == count
    after = tsdf.evaluate(np.array([[1.72, 0.0, 0.4], [1.80, 0.1, 0.5]]))
    np.testing.assert_array_equal(before[0], after[0])
    np.testing.assert_array_equal(before[1], after[1])


def test_growth_beyond_limit_is_refused() -> None:
    tsdf = TsdfVolume(MapperSettings(max_voxels_per_object=1000).tsdf)
    with pytest.raises(MapperError, match="max_voxels_per_object"):
        tsdf.ensure_contains(np.zeros(3), np.ones(3))


def _delta(tsdf: TsdfVolume, box_moved: Box, seed: int = 100) -> float:
    frame = render([box_moved], orbit_pose(7), seed=seed)
    m = measure_delta(
        tsdf,
        frame.segments[0].points.astype(np.float64),
        frame,
        CFG,
    )
    assert m.delta is not None
    return m.delta


def test_delta_is_noise_level_for_an_unchanged_object() -> None:
    tsdf, box = _fused()
    deltas = [_delta(tsdf, box, seed) for seed in (100, 101, 102)]
    # depth noise at 2.3 m range: sigma = 0.023 m, E|e| = 0.018 m
    assert max(deltas) < 0.03
    assert np.std(deltas) < 0.003


@pytest.mark.parametrize("axis", ["dx", "dy"])
def test_delta_grows_with_displacement_past_truncation(axis: str) -> None:
    tsdf, box = _fused()
    shifts = [0.0, 0.1, 0.2, 0.3, 0.5, 0.7, 1.0]
    deltas = [_delta(tsdf, box.moved(**{axis: d})) for d in shifts]
    assert all(b > a for a, b in itertools.pairwise(deltas)), deltas
    assert deltas[-2] > CFG.truncation  # 0.7 m: beyond the truncation distance
    assert deltas[-1] > 2 * CFG.truncation  # 1.0 m: no saturation


@pytest.mark.parametrize(("behind", "phantoms"), [(None, False), (0.25, True)])
def test_no_phantom_surface_behind_corners(behind: float | None, phantoms: bool) -> None:
    """Views sweeping around a box corner: with the short band behind surfaces no surface
    voxel lies more than a voxel outside the box (a full-truncation band behind makes
    phantom surface beyond the corners, which this test would catch)."""
    cfg = MapperSettings() if behind is None else MapperSettings(truncation_behind=behind)
    box = drawer()
    tsdf = TsdfVolume(cfg.tsdf)
    for i in range(12):
        a = -1.2 + 0.2 * i
        eye = (2.0 - 1.8 * np.cos(a), 1.8 * np.sin(a), 1.0)
        frame = render([box], look_at(eye, (2.0, 0.0, 0.4)), seed=i)
        pts = frame.segments[0].points.astype(np.float64)
        tsdf.ensure_contains(pts.min(0) - cfg.grid_padding, pts.max(0) + cfg.grid_padding)
        tsdf.integrate(frame, 1, 3.0)
    surface = tsdf.surface_points(0.5 * cfg.voxel_size)
    lo = np.array(box.center) - 0.5 * np.array(box.size)
    hi = np.array(box.center) + 0.5 * np.array(box.size)
    outside = np.linalg.norm(np.maximum(lo - surface, 0) + np.maximum(surface - hi, 0), axis=1)
    assert surface.shape[0] > 300
    assert (outside.max() > 1.5 * cfg.voxel_size) == phantoms


def _depth_edges_scipy(depth: np.ndarray, instance: np.ndarray, jump: float = 0.1) -> np.ndarray:
    """The depth-edge mask with scipy's 3x3 rank filters (the reference)."""
    d_max = ndimage.maximum_filter(depth, size=3, mode="nearest")
    d_min = ndimage.minimum_filter(depth, size=3, mode="nearest")
    i_max = ndimage.maximum_filter(instance, size=3, mode="nearest")
    i_min = ndimage.minimum_filter(instance, size=3, mode="nearest")
    edges: np.ndarray = (d_max - d_min > jump) | (d_min <= 0.0) | (i_max != i_min)
    return edges


@pytest.mark.parametrize("shape", [(120, 160), (7, 5), (1, 9), (9, 1), (2, 2), (1, 1)])
def test_depth_edges_equal_scipy_rank_filters(shape: tuple[int, int]) -> None:
    rng = np.random.default_rng(shape[0] * 1000 + shape[1])
    for _ in range(5):
        # blocky depth with jumps near the 0.1 m threshold, holes, and blocky instances
        depth = rng.choice([1.0, 1.05, 1.1, 1.2, 2.0, 0.0], size=shape).astype(np.float32)
        depth += rng.normal(0.0, 0.02, shape).astype(np.float32) * (depth > 0)
        instance = rng.choice([-1, 0, 3, 7], size=shape).astype(np.int32)
        np.testing.assert_array_equal(
            depth_edges(depth, instance), _depth_edges_scipy(depth, instance)
        )
    frame = render([drawer(1), drawer(2, y=0.8)], orbit_pose(3), seed=3)
    np.testing.assert_array_equal(
        depth_edges(frame.depth, frame.instance),
        _depth_edges_scipy(frame.depth, frame.instance),
    )


def _evaluate_reference(
    tsdf: TsdfVolume, points: np.ndarray, reference: bool
) -> tuple[np.ndarray, np.ndarray]:
    """Trilinear evaluation one corner at a time on (i, j, k) indices (the reference)."""
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    out = np.full(pts.shape[0], tsdf.truncation)
    g = (pts - tsdf.origin) / tsdf.voxel_size
    base = np.floor(g).astype(np.int64)
    frac = g - base
    shape = np.array(tsdf.shape, dtype=np.int64)
    num = np.zeros(pts.shape[0])
    den = np.zeros(pts.shape[0])
    dist, wgt = tsdf.layer(reference)
    for corner in itertools.product((0, 1), repeat=3):
        idx = base + np.array(corner)
        ok = np.all((idx >= 0) & (idx < shape), axis=1)
        coef = np.prod(np.where(np.array(corner) == 1, frac, 1.0 - frac), axis=1)
        ii = np.where(ok[:, None], idx, 0)
        use = ok & (wgt[ii[:, 0], ii[:, 1], ii[:, 2]] > 0)
        c = np.where(use, coef, 0.0)
        num += c * dist[ii[:, 0], ii[:, 1], ii[:, 2]]
        den += c
    observed = den > 0.5
    out[observed] = num[observed] / den[observed]
    return out, observed


def test_evaluate_equals_the_per_corner_reference() -> None:
    """Bit for bit, on both layers, at points on and off the grid and across its faces."""
    tsdf, box = _fused(4)
    rng = np.random.default_rng(5)
    frame = render([box], orbit_pose(9), seed=9)
    lo, hi = tsdf.origin - 0.2, tsdf.origin + np.array(tsdf.shape) * tsdf.voxel_size + 0.2
    points = np.concatenate(
        [
            frame.segments[0].points.astype(np.float64),
            rng.uniform(lo, hi, (3000, 3)),
            tsdf.voxel_centres(tsdf.surface_index()),  # exactly on lattice points
        ]
    )
    for reference in (False, True):
        got = tsdf.evaluate(points, reference)
        want = _evaluate_reference(tsdf, points, reference)
        assert got[1].any() and not got[1].all()
        np.testing.assert_array_equal(got[1], want[1])
        assert got[0].tobytes() == want[0].tobytes()


def test_delta_with_fast_trees_equals_default_trees(monkeypatch: pytest.MonkeyPatch) -> None:
    """The unbalanced k-d trees give exactly the Delta of scipy's default trees."""
    tsdf, box = _fused()
    fast = [_delta(tsdf, box.moved(dx=d), seed) for seed, d in enumerate((0.0, 0.1, 0.4))]
    monkeypatch.setattr(delta_module, "_tree", cKDTree)
    default = [_delta(tsdf, box.moved(dx=d), seed) for seed, d in enumerate((0.0, 0.1, 0.4))]
    assert fast == default


def _integrate_reference(
    tsdf: TsdfVolume, frame: FrameObservation, instance_id: int, edges: np.ndarray
) -> None:
    """Projective integration with (i, j, k) recovered from the raveled in-front indices
    (the reference of TsdfVolume.integrate's whole-grid x, y)."""
    R, t = frame.T_world_camera[:3, :3], frame.T_world_camera[:3, 3]
    cam = frame.camera
    c0 = (tsdf.origin - t) @ R
    step = tsdf.voxel_size * R
    nx, ny, nz = tsdf.shape
    ix = np.arange(nx, dtype=np.float64)[:, None, None]
    iy = np.arange(ny, dtype=np.float64)[None, :, None]
    iz = np.arange(nz, dtype=np.float64)[None, None, :]
    Z = (c0[2] + step[0, 2] * ix + step[1, 2] * iy + step[2, 2] * iz).ravel()
    front = np.flatnonzero((Z > 1e-3) & (3.0 + tsdf.truncation >= Z))
    i, rem = np.divmod(front, ny * nz)
    j, k = np.divmod(rem, nz)
    z = Z[front]
    x = c0[0] + step[0, 0] * i + step[1, 0] * j + step[2, 0] * k
    y = c0[1] + step[0, 1] * i + step[1, 1] * j + step[2, 1] * k
    col = np.rint(cam.fx * x / z + cam.cx)
    row = np.rint(cam.fy * y / z + cam.cy)
    inside = (col >= 0) & (col < cam.width) & (row >= 0) & (row < cam.height)
    flat, z = front[inside], z[inside]
    pix = row[inside].astype(np.int64) * cam.width + col[inside].astype(np.int64)
    d = frame.depth.ravel()[pix].astype(np.float64)
    own = frame.instance.ravel()[pix] == instance_id
    sdf = np.minimum(d, 3.0) - z
    behind = np.where(edges.ravel()[pix], 0.0, -tsdf.truncation_behind)
    surface = (d > 0) & (d <= 3.0) & own & (sdf >= behind)
    update = surface | ((d > 0) & (sdf > tsdf.truncation))
    flat = flat[update]
    sdf = np.clip(sdf[update], -tsdf.truncation, tsdf.truncation)
    dv, wv = tsdf.distance.reshape(-1), tsdf.weight.reshape(-1)
    w_old = wv[flat].astype(np.float64)
    dv[flat] = ((dv[flat] * w_old + sdf) / (w_old + 1.0)).astype(np.float32)
    wv[flat] = np.minimum(w_old + 1.0, tsdf.max_weight).astype(np.float32)


def test_integrate_equals_the_index_recovering_reference() -> None:
    """The live layer bit for bit after fusing frames from around the box."""
    box = drawer()
    ours = TsdfVolume(CFG.tsdf)
    # orbit views (the whole grid in front, within range) and views from 3 m away, where
    # the far part of the grid lies beyond depth_range + truncation
    poses = [orbit_pose(i) for i in range(4)] + [
        look_at((-1.0, y, 0.6), (2.0, 0.0, 0.4)) for y in (-0.5, 0.5)
    ]
    for i, pose in enumerate(poses):
        frame = render([box, drawer(2, y=0.7)], pose, seed=i)
        pts = frame.segments[0].points.astype(np.float64)
        ours.ensure_contains(pts.min(0) - CFG.grid_padding, pts.max(0) + CFG.grid_padding)
        ref = ours.copy()
        edges = depth_edges(frame.depth, frame.instance)
        ours.integrate(frame, 1, 3.0, edges)
        _integrate_reference(ref, frame, 1, edges)
        assert ours.distance.tobytes() == ref.distance.tobytes()
        assert ours.weight.tobytes() == ref.weight.tobytes()
    assert ours.observed_count() > 1000


def test_surface_index_is_argwhere_and_follows_every_change() -> None:
    """Same rows and memory layout as np.argwhere; recomputed after integration, growth
    or a replaced array; read-only."""
    tsdf, box = _fused(2)

    def argwhere(band: float, reference: bool) -> np.ndarray:
        dist, wgt = tsdf.layer(reference)
        return np.argwhere((wgt > 0) & (np.abs(dist) < band)).astype(np.int64)

    def check() -> None:
        for band, reference in ((0.05, False), (0.025, False), (0.05, True)):
            got, want = tsdf.surface_index(band, reference), argwhere(band, reference)
            np.testing.assert_array_equal(got, want)
            assert got.strides == want.strides and got.dtype == want.dtype
            np.testing.assert_array_equal(
                tsdf.surface_points(band, reference), tsdf.voxel_centres(want)
            )

    check()
    first = tsdf.surface_index()
    assert tsdf.surface_index() is first and not first.flags.writeable
    frame = render([box], orbit_pose(5), seed=5)
    tsdf.integrate(frame, 1, 3.0)
    assert tsdf.surface_index() is not first
    check()
    tsdf.ensure_contains(tsdf.origin - 0.2, tsdf.origin)
    check()
    tsdf.distance = np.full_like(tsdf.distance, 0.01)
    check()


def test_object_depth_edges_equal_depth_edges_on_every_object_pixel() -> None:
    """Equal to the whole-image mask inside the objects' bounding box (so at every pixel
    of an object, the only pixels integration reads it at), False outside it."""
    rng = np.random.default_rng(11)
    frames = [render([drawer(1), drawer(2, y=0.8)], orbit_pose(i), seed=i) for i in (0, 4, 8)]
    for frame in frames:
        full = depth_edges(frame.depth, frame.instance)
        got = object_depth_edges(frame.depth, frame.instance)
        rows = np.flatnonzero((frame.instance >= 0).any(axis=1))
        cols = np.flatnonzero((frame.instance >= 0).any(axis=0))
        inner = (slice(rows[0], rows[-1] + 1), slice(cols[0], cols[-1] + 1))
        np.testing.assert_array_equal(got[inner], full[inner])
        outside = np.ones_like(got)
        outside[inner] = False
        assert not got[outside].any() and full[outside].any()
    # objects touching the image border, a single object pixel, and none
    depth = rng.uniform(0.5, 3.0, (30, 40)).astype(np.float32)
    corners: list[tuple[slice | int, slice | int]] = [
        (slice(0, 5), slice(0, 7)),
        (slice(25, 30), slice(33, 40)),
        (3, 4),
    ]
    for corner in corners:
        instance = np.full((30, 40), -1, np.int32)
        instance[corner] = 5
        full = depth_edges(depth, instance)
        got = object_depth_edges(depth, instance)
        np.testing.assert_array_equal(got[instance >= 0], full[instance >= 0])
    assert not object_depth_edges(depth, np.full((30, 40), -1, np.int32)).any()


def test_integration_with_object_edges_equals_whole_image_edges() -> None:
    box = drawer()
    a = TsdfVolume(CFG.tsdf)
    for i in range(6):
        frame = render([box, drawer(2, y=0.7)], orbit_pose(i), seed=i)
        pts = frame.segments[0].points.astype(np.float64)
        a.ensure_contains(pts.min(0) - CFG.grid_padding, pts.max(0) + CFG.grid_padding)
        b = a.copy()
        a.integrate(frame, 1, 3.0, object_depth_edges(frame.depth, frame.instance))
        b.integrate(frame, 1, 3.0, depth_edges(frame.depth, frame.instance))
        layers = zip(a.layer(False) + a.layer(True), b.layer(False) + b.layer(True), strict=True)
        assert all(x.tobytes() == y.tobytes() for x, y in layers)
