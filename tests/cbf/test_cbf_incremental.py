"""GridBuilder (rebuild only what changed) against build_grid (everything, every time):
bit-identical grids over random sequences of library changes."""

from __future__ import annotations

import dataclasses
from typing import Literal

import numpy as np
import pytest

from services.cbf.builder import GridBuilder
from services.cbf.compose import build_grid
from services.cbf.config import CbfSettings
from services.cbf.errors import CbfError
from services.cbf.objects import CbfObject
from tests.cbf.cbf_fixtures import box_tsdf


def random_object(rng: np.random.Generator, oid: int) -> CbfObject:
    voxel = float(rng.choice([0.05, 0.05, 0.04]))
    return box_tsdf(
        (float(rng.uniform(-2, 2)), float(rng.uniform(-2, 2))),
        (float(rng.uniform(0.1, 0.4)), float(rng.uniform(0.1, 0.4))),
        float(rng.uniform(0.4, 1.0)),
        object_id=oid,
        consistency=float(rng.choice([0.5, 0.8, 1.0, float(rng.uniform(0.4, 1.0))])),
        stationarity=int(rng.integers(0, 2)),
        heading=float(rng.uniform(-3, 3)),
        voxel=voxel,
    )


def mutate(rng: np.random.Generator, objs: list[CbfObject], next_id: int) -> int:
    """One random change of the kinds a mapper makes (or none)."""
    kind = rng.choice(
        ["none", "tsdf", "move", "class", "ev", "same_ev", "add", "remove", "swap", "copy"]
    )
    k = int(rng.integers(len(objs))) if objs else 0
    if kind == "add" or not objs:
        objs.insert(int(rng.integers(len(objs) + 1)), random_object(rng, next_id))
        return next_id + 1
    o = objs[k]
    if kind == "tsdf":  # integrate: a few voxels change
        d = o.distance.copy()
        idx = tuple(rng.integers(0, n, 20) for n in d.shape)
        d[idx] = np.clip(d[idx] + rng.normal(0, 0.05, 20), -0.3, 0.3)
        objs[k] = dataclasses.replace(o, distance=d.astype(np.float32))
    elif kind == "move":  # the library moves an object's voxel grid a little
        objs[k] = dataclasses.replace(o, origin=o.origin + np.array([0.05, -0.05, 0.0]))
    elif kind == "class":
        objs[k] = dataclasses.replace(o, stationarity=1 - o.stationarity)
    elif kind == "ev":
        objs[k] = dataclasses.replace(o, consistency=float(rng.uniform(0.4, 1.0)))
    elif kind == "same_ev" and len(objs) > 1:  # two objects now share (slope, bias)
        other = objs[(k + 1) % len(objs)]
        objs[k] = dataclasses.replace(
            o, consistency=other.consistency, stationarity=other.stationarity
        )
    elif kind == "remove" and len(objs) > 1:
        del objs[k]
    elif kind == "swap" and len(objs) > 1:  # library order changes
        j = (k + 1) % len(objs)
        objs[k], objs[j] = objs[j], objs[k]
    elif kind == "copy":  # same values in new arrays (every decode makes new ones)
        objs[k] = dataclasses.replace(o, distance=o.distance.copy(), weight=o.weight.copy())
    return next_id


@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize("mode", ["semantic", "geometric"])
def test_builder_is_bit_identical_to_the_full_rebuild(
    seed: int, mode: Literal["semantic", "geometric"]
) -> None:
    rng = np.random.default_rng(seed)
    settings = CbfSettings(mode=mode, margin=3.0)
    objs = [random_object(rng, i) for i in range(int(rng.integers(1, 6)))]
    next_id = len(objs)
    builder = GridBuilder()
    reused = 0
    for step in range(25):
        if step == 12:  # a live settings change starts from scratch
            settings = settings.model_copy(update={"bias": 0.2})
        got, want = builder.build(objs, settings), build_grid(objs, settings)
        assert np.array_equal(got.origin, want.origin)
        assert got.h.tobytes() == want.h.tobytes(), step
        assert got.object_id.tobytes() == want.object_id.tobytes(), step
        assert got.params == want.params and got.mode == want.mode
        reused += builder.reused
        next_id = mutate(rng, objs, next_id)
    assert reused > 0  # the fast path ran


def test_one_changed_object_is_the_only_one_sampled_and_transformed() -> None:
    rng = np.random.default_rng(1)
    settings = CbfSettings(margin=3.0)
    objs = [random_object(rng, i) for i in range(6)]
    # distinct E[v]: every object its own transform
    objs = [dataclasses.replace(o, consistency=0.5 + 0.07 * i) for i, o in enumerate(objs)]
    builder = GridBuilder()
    builder.build(objs, settings)
    lo = [o.origin[:2].min() for o in objs]
    k = int(np.argsort(lo)[3])  # an object inside, so the grid extent stays
    objs[k] = dataclasses.replace(objs[k], consistency=objs[k].consistency * 0.9)
    got = builder.build(objs, settings)
    assert (builder.rebuilt, builder.reused, builder.transforms) == (0, 6, 1)
    assert got.h.tobytes() == build_grid(objs, settings).h.tobytes()
    d = objs[k].distance.copy()
    d[0, 0, 0] = -d[0, 0, 0] if d[0, 0, 0] != 0 else 0.1  # below the band: same surface
    objs[k] = dataclasses.replace(objs[k], distance=d)
    got = builder.build(objs, settings)
    assert (builder.rebuilt, builder.reused, builder.transforms) == (1, 5, 0)
    assert got.h.tobytes() == build_grid(objs, settings).h.tobytes()
    d = d.copy()
    d[1, d.shape[1] // 2, :] = 0.0  # a voxel column in the band becomes surface
    objs[k] = dataclasses.replace(objs[k], distance=d)
    got = builder.build(objs, settings)
    assert (builder.rebuilt, builder.reused, builder.transforms) == (1, 5, 1)
    assert got.h.tobytes() == build_grid(objs, settings).h.tobytes()
    builder.build(objs, settings)
    assert (builder.rebuilt, builder.reused, builder.transforms) == (0, 6, 0)


def test_builder_rejects_what_build_grid_rejects_and_keeps_its_state() -> None:
    rng = np.random.default_rng(2)
    settings = CbfSettings(margin=3.0)
    objs = [random_object(rng, i) for i in range(3)]
    builder = GridBuilder()
    first = builder.build(objs, settings)
    bad = objs.copy()
    d = bad[1].distance.copy()
    d[0, 0, 0] = np.nan
    bad[1] = dataclasses.replace(bad[1], distance=d)
    bad_weight = objs.copy()  # same distance array as before, a new weight array
    w = bad_weight[2].weight.copy()
    w[1, 1, 1] = -1.0
    bad_weight[2] = dataclasses.replace(bad_weight[2], weight=w)
    for lib in (bad, bad_weight, [objs[0], objs[0]]):
        with pytest.raises(CbfError) as want:
            build_grid(lib, settings)
        with pytest.raises(CbfError) as got:
            builder.build(lib, settings)
        assert str(got.value) == str(want.value)
    again = builder.build(objs, settings)
    assert again.h.tobytes() == first.h.tobytes()
