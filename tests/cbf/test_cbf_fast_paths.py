"""build_grid's fast paths against the plain reference (tests/cbf/reference_grid.py, the
algorithm as it was before them): bit-identical h and object_id on random libraries."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from scipy import ndimage

from services.cbf.builder import GridBuilder
from services.cbf.compose import CbfGridResult, build_grid
from services.cbf.config import CbfSettings
from services.cbf.objects import CbfObject
from tests.cbf.cbf_fixtures import box_sdf, box_tsdf
from tests.cbf.reference_grid import reference_build_grid


def ring(
    center: tuple[float, float], half: float, wall: float, *, object_id: int, voxel: float
) -> CbfObject:
    """A square ring (hollow box, open space inside its walls), truncated at 0.3 m."""
    pad, height, trunc = 0.35, 0.8, 0.3
    r = half + pad
    lo = np.array([center[0] - r, center[1] - r, -pad])
    k_lo = np.floor(lo / voxel)
    n = np.ceil((np.array([center[0] + r, center[1] + r, height + pad]) - lo) / voxel)
    origin = k_lo * voxel
    axes = [origin[i] + np.arange(int(n[i]) + 1) * voxel for i in range(3)]
    pts = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1)
    c = np.array([center[0], center[1], height / 2])
    outer = box_sdf(pts, c, np.array([half, half, height / 2]), 0.0)
    inner = box_sdf(pts, c, np.array([half - wall, half - wall, height]), 0.0)
    sdf = np.maximum(outer, -inner)
    return CbfObject(
        id=object_id,
        stationarity=1,
        consistency=0.9,
        origin=origin,
        voxel_size=voxel,
        distance=np.clip(sdf, -trunc, trunc).astype(np.float32),
        weight=np.ones(sdf.shape, dtype=np.float32),
    )


def random_library(rng: np.random.Generator, n: int, spread: float) -> list[CbfObject]:
    """Random boxes (some sharing E[v] and class, some partly unobserved) and a ring."""
    shared = [0.5, 0.8, 1.0]
    objs: list[CbfObject] = []
    for i in range(n):
        voxel = float(rng.choice([0.05, 0.05, 0.04, 0.03]))
        ev = float(rng.choice([*shared, rng.uniform(0.0, 1.0)]))
        obj = box_tsdf(
            (float(rng.uniform(-spread, spread)), float(rng.uniform(-spread, spread))),
            (float(rng.uniform(0.1, 0.5)), float(rng.uniform(0.1, 0.5))),
            float(rng.uniform(0.3, 1.2)),
            object_id=3 * i + 1,
            consistency=ev,
            stationarity=int(rng.integers(0, 2)),
            heading=float(rng.uniform(-math.pi, math.pi)),
            voxel=voxel,
            origin_offset=(
                float(rng.choice([0.0, rng.uniform(0, voxel)])),
                float(rng.choice([0.0, rng.uniform(0, voxel)])),
                0.0,
            ),
            observed_depth=[None, 0.1][int(rng.integers(0, 2))],
        )
        if rng.random() < 0.3:  # scattered unobserved voxels
            keep = rng.random(obj.weight.shape) >= 0.3
            obj = dataclasses.replace(obj, weight=obj.weight * keep)
        objs.append(obj)
    if rng.random() < 0.5:
        objs.insert(
            int(rng.integers(len(objs) + 1)),
            ring(
                (float(rng.uniform(-spread, spread)), float(rng.uniform(-spread, spread))),
                float(rng.uniform(0.4, 0.8)),
                0.1,
                object_id=1000,
                voxel=float(rng.choice([0.05, 0.04])),
            ),
        )
    return objs


def assert_same(got: CbfGridResult, want: CbfGridResult) -> None:
    assert np.array_equal(got.origin, want.origin)
    assert got.h.dtype == want.h.dtype and got.h.shape == want.h.shape
    assert got.h.tobytes() == want.h.tobytes()
    assert got.object_id.tobytes() == want.object_id.tobytes()
    assert got.params == want.params and got.mode == want.mode


SETTINGS = [
    pytest.param(CbfSettings(), id="semantic"),
    pytest.param(CbfSettings(mode="geometric"), id="geometric"),
    pytest.param(CbfSettings(cutoff=0.6, bias=0.3, margin=1.1, resolution=0.04), id="small-4cm"),
    pytest.param(CbfSettings(lambda_c=0.5, bias=0.0, margin=4.0), id="wide-windows"),
]


@pytest.mark.parametrize("seed", range(8))
@pytest.mark.parametrize("cfg", SETTINGS)
def test_build_grid_is_bit_identical_to_the_reference(seed: int, cfg: CbfSettings) -> None:
    rng = np.random.default_rng(100 + seed)
    objs = random_library(rng, int(rng.integers(1, 9)), spread=float(rng.choice([0.5, 2.0])))
    assert_same(build_grid(objs, cfg), reference_build_grid(objs, cfg))


def test_ring_interior_is_filled_and_matches_the_reference() -> None:
    objs = [ring((0.0, 0.0), 0.6, 0.1, object_id=1, voxel=0.05)]
    got = build_grid(objs, CbfSettings())
    assert_same(got, reference_build_grid(objs, CbfSettings()))
    centre = np.round(-got.origin / got.resolution).astype(int)
    assert got.h[centre[1], centre[0]] < 0  # enclosed by the wall: inside


def test_builder_frames_are_bit_identical_to_the_reference() -> None:
    """Frames where one object's E[v], TSDF (zero-level set kept or changed) or pose
    changes, as the bench measures them."""
    rng = np.random.default_rng(7)
    cfg = CbfSettings(margin=3.0)
    objs = random_library(rng, 10, spread=2.0)
    builder = GridBuilder()
    assert_same(builder.build(objs, cfg), reference_build_grid(objs, cfg))
    for step in range(12):
        k = int(rng.integers(len(objs)))
        o = objs[k]
        kind = step % 4
        if kind == 0:
            objs[k] = dataclasses.replace(o, consistency=float(rng.uniform(0.2, 1.0)))
        elif kind == 1:  # far from the surface: the zero-level set stays
            d = o.distance.copy()
            d[d.shape[0] // 2, 0, :] += 0.01
            objs[k] = dataclasses.replace(o, distance=d)
        elif kind == 2:  # a voxel column in the band becomes surface
            d = o.distance.copy()
            d[1, d.shape[1] // 2, :] = 0.0
            objs[k] = dataclasses.replace(o, distance=d)
        else:
            objs[k] = dataclasses.replace(o, origin=o.origin + np.array([0.05, 0.0, 0.0]))
        assert_same(builder.build(objs, cfg), reference_build_grid(objs, cfg))


@pytest.mark.parametrize("seed", range(8))
def test_builder_on_crowded_libraries_is_bit_identical_to_the_reference(seed: int) -> None:
    """Overlapping objects (ties at -bias on shared surface cells), E[v] up and down,
    class flips, reorders, removals, additions, zero-level sets growing or shrinking and
    voxel grids moving: every frame against the reference."""
    rng = np.random.default_rng(200 + seed)
    cfg = CbfSettings(margin=3.0, mode="semantic" if seed % 3 else "geometric")
    objs = random_library(rng, 6, spread=0.4)
    builder = GridBuilder()
    next_id, reused = 5000, 0
    for _ in range(30):
        assert_same(builder.build(objs, cfg), reference_build_grid(objs, cfg))
        reused += builder.reused
        k = int(rng.integers(len(objs)))
        o = objs[k]
        kind = int(rng.integers(9))
        if kind == 0:
            objs[k] = dataclasses.replace(o, consistency=min(1.0, o.consistency * 1.2))
        elif kind == 1:
            objs[k] = dataclasses.replace(o, consistency=o.consistency * 0.8)
        elif kind == 2:
            objs[k] = dataclasses.replace(o, stationarity=1 - o.stationarity)
        elif kind == 3 and len(objs) > 1:
            j = (k + 1) % len(objs)
            objs[k], objs[j] = objs[j], objs[k]
        elif kind == 4 and len(objs) > 2:
            del objs[k]
        elif kind == 5:
            objs.insert(k, random_library(rng, 1, spread=0.4)[0])
            objs[k] = dataclasses.replace(objs[k], id=next_id)
            next_id += 1
        elif kind == 6:  # the zero-level set grows or shrinks by a voxel column
            d = o.distance.copy()
            i, j = (int(rng.integers(1, n - 1)) for n in d.shape[:2])
            d[i, j, :] = 0.0 if d[i, j, d.shape[2] // 2] > 0.15 else 0.3
            objs[k] = dataclasses.replace(o, distance=d)
        elif kind == 7:  # the voxel grid moves by a voxel
            step = np.array([o.voxel_size * float(rng.choice([-1, 1])), 0.0, 0.0])
            objs[k] = dataclasses.replace(o, origin=o.origin + step)
        else:  # the same E[v] as another object: the two share a group
            other = objs[(k + 1) % len(objs)]
            objs[k] = dataclasses.replace(
                o, consistency=other.consistency, stationarity=other.stationarity
            )
    assert reused > 0


@pytest.mark.parametrize("res", [0.05, 0.04, 0.03, 0.1])
def test_feature_transform_of_a_window_is_a_crop_of_a_larger_one(res: float) -> None:
    """What the builder's reuse of a group's distances on a smaller window relies on:
    scipy's nearest cell is the same for any window holding every feature."""
    rng = np.random.default_rng(int(res * 1000))
    for trial in range(300):
        hh, ww = (int(n) for n in rng.integers(20, 100, 2))
        feat = np.zeros((hh, ww), dtype=bool)
        cy, cx = hh // 2, ww // 2
        if trial % 2:
            feat[cy - int(rng.integers(0, 8)) : cy + 1, cx : cx + int(rng.integers(1, 8))] = True
        n = int(rng.integers(1, 40))
        feat[rng.integers(cy - 9, cy + 9, n), rng.integers(cx - 9, cx + 9, n)] = True
        ys, xs = np.nonzero(feat)
        y0, x0 = int(rng.integers(0, ys.min() + 1)), int(rng.integers(0, xs.min() + 1))
        y1, x1 = int(rng.integers(ys.max() + 1, hh + 1)), int(rng.integers(xs.max() + 1, ww + 1))
        big = ndimage.distance_transform_edt(
            ~feat, sampling=res, return_distances=False, return_indices=True
        )
        small = ndimage.distance_transform_edt(
            ~feat[y0:y1, x0:x1], sampling=res, return_distances=False, return_indices=True
        )
        assert np.array_equal(big[0, y0:y1, x0:x1] - y0, small[0])
        assert np.array_equal(big[1, y0:y1, x0:x1] - x0, small[1])


def test_a_replaced_group_that_moves_behind_a_kept_one_gives_up_its_ties() -> None:
    """Two overlapping objects of one class tie at -bias on their shared surface cells,
    where the first in the library wins. Removing the objects before them puts the other
    one first: after an E[v] change of the first the shared cells must go to the other."""
    a = box_tsdf((-1.5, 0.0), (0.2, 0.2), object_id=1, consistency=0.6)
    b = box_tsdf((1.5, 0.0), (0.2, 0.2), object_id=2, consistency=0.7)
    k = box_tsdf((0.0, 0.0), (0.3, 0.3), object_id=3, consistency=0.8)
    g = box_tsdf((0.2, 0.0), (0.3, 0.3), object_id=4, consistency=0.9)
    x = box_tsdf((0.0, 1.5), (0.2, 0.2), object_id=5, consistency=0.5)
    shape = (121, 121, 2)  # no surface, only the grid's extent, the same in both libraries
    extent = CbfObject(
        id=6,
        stationarity=1,
        consistency=1.0,
        origin=np.array([-3.0, -3.0, 0.1]),
        voxel_size=0.05,
        distance=np.full(shape, 0.3, dtype=np.float32),
        weight=np.ones(shape, dtype=np.float32),
    )
    cfg = CbfSettings(margin=3.0)
    builder = GridBuilder()
    first = builder.build([a, b, k, g, extent], cfg)
    assert_same(first, reference_build_grid([a, b, k, g, extent], cfg))
    lib = [x, g, dataclasses.replace(k, consistency=0.75), extent]
    got = builder.build(lib, cfg)
    assert builder.reused == 3  # k, g and the extent: the builder went the incremental way
    want = reference_build_grid(lib, cfg)
    assert_same(got, want)
    # the tie cells changed hands
    moved = (first.h == -cfg.bias) & (first.object_id == 3) & (want.object_id == 4)
    assert np.any(moved & (want.h == -cfg.bias))
