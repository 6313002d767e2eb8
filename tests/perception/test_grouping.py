"""Counting-based grouping (voxels, cells) against the straightforward computation.

The references group with a dict and sum each group's values in input order, as the
sorting implementations (``np.unique`` + ``np.bincount``) did: the results must be equal
to the last bit, on both the counting path and the sorting fallback.
"""

from __future__ import annotations

import math
from collections import defaultdict
from collections.abc import Sequence

import numpy as np
import numpy.typing as npt
import pytest

from services.perception.backproject import ray_points, take, voxel_average
from services.perception.grouping import dense_limit
from services.perception.static_map import cell_average


def reference_means(
    groups: Sequence[tuple[int, ...]], values: np.ndarray
) -> dict[tuple[int, ...], np.ndarray]:
    """Per group, the float64 mean of its rows of ``values``, summed in input order."""
    sums: dict[tuple[int, ...], list[float]] = defaultdict(lambda: [0.0] * values.shape[1])
    counts: dict[tuple[int, ...], int] = defaultdict(int)
    for g, row in zip(groups, values.tolist(), strict=True):
        acc = sums[g]
        for a, v in enumerate(row):
            acc[a] += v
        counts[g] += 1
    return {g: np.array(s) / counts[g] for g, s in sums.items()}


def _cell_reference(xy: np.ndarray, cell: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    ij: list[tuple[int, ...]] = [tuple(r) for r in np.floor(xy / cell).astype(int).tolist()]
    means = reference_means(ij, xy)
    keys = sorted(means)
    packed = np.array([(i << 32) + j for i, j in keys], dtype=np.int64)
    counts = np.array([ij.count(k) for k in keys], dtype=np.int64)
    return packed, np.array([means[k] for k in keys]), counts


@pytest.mark.parametrize("spread", [3.0, 5000.0], ids=["counting", "sorting"])
def test_cell_average_equals_the_reference(spread: float) -> None:
    rng = np.random.default_rng(1)
    xy = rng.uniform(-spread, spread, (2000, 2))
    xy[:300] = xy[:1] + rng.normal(0.0, 0.01, (300, 2))  # a crowded cell or few
    if spread > 100.0:  # the box is far beyond dense_limit: the sorting path
        assert math.prod(np.ptp(np.floor(xy / 0.05), axis=0) + 1) > dense_limit(len(xy))
    narrow = xy.astype(np.float32)
    # a cell boundary that a float64 quotient puts elsewhere: two cells, not one
    narrow[1:3] = [[-1.35, 0.01], [-1.36, 0.01]]
    for p in (xy, narrow):  # cells of p / size in p's type
        keys, means, counts = cell_average(p, 0.05)
        ref_keys, ref_means, ref_counts = _cell_reference(p, 0.05)
        np.testing.assert_array_equal(keys, ref_keys)
        np.testing.assert_array_equal(counts, ref_counts)
        np.testing.assert_array_equal(means, ref_means)  # same order of additions: exact


def test_cell_average_of_nothing_is_empty() -> None:
    keys, means, counts = cell_average(np.zeros((0, 2)), 0.05)
    assert keys.shape == (0,) and means.shape == (0, 2) and counts.shape == (0,)


def _voxel_reference(
    points: np.ndarray, labels: np.ndarray, size: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    half = 1 << 15
    q = np.floor(points / np.float32(size)).tolist()
    groups = [
        (int(lab), *(min(max(int(c), -half), half - 1) for c in row))
        for lab, row in zip(labels.tolist(), q, strict=True)
    ]
    means = reference_means(groups, points.astype(np.float64))
    keys = sorted(means)
    return (
        np.array([means[k] for k in keys], dtype=np.float32),
        np.array([k[0] for k in keys], dtype=np.int32),
        np.array([groups.count(k) for k in keys], dtype=np.int64),
    )


@pytest.mark.parametrize(
    ("spread", "n_labels"),
    [(0.3, 4), (0.3, 1), (4000.0, 4)],
    ids=["counting", "counting-one-label", "sorting"],
)
def test_voxel_average_equals_the_reference(spread: float, n_labels: int) -> None:
    rng = np.random.default_rng(2)
    points = rng.uniform(-spread, spread, (3000, 3)).astype(np.float32)
    points[:500] = points[:1] + rng.normal(0.0, 0.02, (500, 3)).astype(np.float32)
    if spread > 100.0:  # also beyond the key range at 0.05 m: clipped to its edge
        points[-5:] = [
            [3000.0, 0, 0],
            [-3000.0, 1, 1],
            [0, 5000.0, 0],
            [0, 0, -4000.0],
            [3100.0, 0, 0],
        ]  # the first and the last share the edge voxel
    labels = rng.integers(0, n_labels, len(points)).astype(np.int32) + 3
    labels[-5:] = 3
    box = n_labels * math.prod(np.ptp(np.floor(points / np.float32(0.05)), axis=0) + 1)
    assert (box > dense_limit(len(points))) == (spread > 100.0)
    wide = points.astype(np.float64)
    # a voxel boundary that a float32 quotient rounds across: one voxel, not two
    wide[1:3] = [[0.01, 4.29999994, 0.01], [0.01, 4.27, 0.01]]
    labels[1:3] = labels[0]
    for p in (points, wide):  # voxels of p / size in p's type
        got = voxel_average(p, labels, 0.05)
        ref = _voxel_reference(p, labels, 0.05)
        for g, r in zip(got, ref, strict=True):
            assert np.asarray(g).dtype == r.dtype
            np.testing.assert_array_equal(g, r)  # same order of additions: exact


def test_voxel_average_clips_to_the_key_range() -> None:
    # every point beyond the key range along x: clipped into one slab of edge voxels
    rng = np.random.default_rng(8)
    points = (rng.uniform(-0.3, 0.3, (2000, 3)) + np.array([2000.0, 0.0, 0.0])).astype(np.float32)
    points[:1000, 0] += 500.0
    labels = rng.integers(0, 3, len(points)).astype(np.int32)
    got = voxel_average(points, labels, 0.05)
    ref = _voxel_reference(points, labels, 0.05)
    assert len(got[0]) < 3 * 13 * 13  # the two x-slabs merged at the edge
    for g, r in zip(got, ref, strict=True):
        np.testing.assert_array_equal(g, r)


def test_ray_points_and_take_equal_the_plain_expressions() -> None:
    rng = np.random.default_rng(3)
    depth = rng.uniform(0.0, 5.0, (7, 9)).astype(np.float32)
    rays = rng.normal(0.0, 1.0, (3, 7, 9)).astype(np.float32)
    offset = np.array([0.2, -0.1, 0.4], np.float32)
    p = ray_points(depth, rays, offset)
    plain: npt.NDArray[np.float32] = depth[..., None] * np.moveaxis(rays, 0, -1) + offset
    assert p.shape == (7, 9, 3) and p.dtype == np.float32
    np.testing.assert_array_equal(p, plain)
    mask = depth > 2.0
    for points in (p, np.ascontiguousarray(plain)):
        np.testing.assert_array_equal(take(points, mask), plain[mask])
        xy = take(points, mask, 2, np.float64)
        assert xy.dtype == np.float64 and xy.flags.c_contiguous
        np.testing.assert_array_equal(xy, plain[mask][:, :2].astype(np.float64))
    wide = plain.astype(np.float64)  # the dtype is kept unless one is asked for
    assert take(wide, mask).dtype == np.float64
    np.testing.assert_array_equal(take(wide, mask), wide[mask])
