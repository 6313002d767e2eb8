"""Edge-preserving block averaging of the localisation's source points."""

from __future__ import annotations

import numpy as np

from services.perception.backproject import backproject, take, transform
from services.perception.decimate import block_footprints
from tests.perception.test_backproject import CAMERA, T_BC, WALL_X, synthetic_depth


def points_of(depth: np.ndarray) -> np.ndarray:
    return transform(T_BC, backproject(depth, CAMERA))


def test_one_by_one_blocks_are_every_masked_pixel_in_order() -> None:
    depth, wall = synthetic_depth(0.02, seed=1)
    p = points_of(depth)
    out = block_footprints(p, depth, wall, 1, 1, 0.1, 3)
    assert out.dtype == np.float64
    np.testing.assert_array_equal(out, take(p, wall, 2, np.float64))


def test_tall_blocks_divide_the_depth_noise_along_the_rays() -> None:
    sigma = 0.03  # the high preset's depth noise
    depth, wall = synthetic_depth(sigma, seed=2)
    p = points_of(depth)
    single = block_footprints(p, depth, wall, 1, 1, 0.1, 3)[:, 0] - WALL_X
    blocks = block_footprints(p, depth, wall, 16, 1, 0.1, 3)[:, 0] - WALL_X
    assert 0.8 * sigma < single.std() < 1.05 * sigma
    # 16 rows of wall per full block: noise / 4 (partial blocks at the wall's foot more)
    assert blocks.std() < 0.35 * sigma
    assert abs(blocks.mean()) < 0.004
    assert len(blocks) < len(single) / 10


def test_a_block_across_two_surfaces_keeps_the_majority_one() -> None:
    depth = np.full((8, 4), 2.0, np.float32)
    depth[6:, :] = 3.0  # two rows of each column belong to a surface 1 m behind
    p = np.zeros((8, 4, 3), np.float32)
    p[..., 0] = depth  # x = depth, y = column
    p[..., 1] = np.arange(4, dtype=np.float32)[None, :]
    out = block_footprints(p, depth, np.ones((8, 4), bool), 8, 1, 0.1, 3)
    np.testing.assert_allclose(out[:, 0], 2.0)  # not 2.25, the plain mean
    np.testing.assert_allclose(out[:, 1], [0.0, 1.0, 2.0, 3.0])


def test_sparse_blocks_are_dropped_and_partial_blocks_at_the_border_kept() -> None:
    depth = np.full((10, 3), 1.5, np.float32)  # 10 rows: a full block of 8 and one of 2
    p = np.zeros((10, 3, 3), np.float32)
    p[..., 0] = depth
    p[..., 1] = np.arange(3, dtype=np.float32)[None, :]
    mask = np.ones((10, 3), bool)
    mask[:, 2] = False
    mask[:6, 2] = True  # column 2: 6 pixels in its first block
    mask[:7, 1] = False  # column 1: 1 pixel in its first block
    out = block_footprints(p, depth, mask, 8, 1, 0.1, 3)
    # row-major blocks: (0,0), (0,2) full enough; (0,1) too sparse; row 2 of blocks has
    # two pixels per column: below min_pixels
    np.testing.assert_allclose(out, [[1.5, 0.0], [1.5, 2.0]])
    out2 = block_footprints(p, depth, mask, 8, 1, 0.1, 2)
    np.testing.assert_allclose(out2[:, 1], [0.0, 2.0, 0.0, 1.0])  # (1,2) has no pixel
    assert block_footprints(p, depth, np.zeros_like(mask), 8, 1, 0.1, 1).shape == (0, 2)
