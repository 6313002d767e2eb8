"""The CBF core against docs/math.md section 2: contour distances, properties, brute force."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pydantic import ValidationError

from services.cbf.compose import build_grid
from services.cbf.config import CbfSettings
from services.cbf.errors import CbfError
from services.cbf.objects import CbfObject, grid_geometry, object_slope_bias, validate_library
from services.cbf.surface import sample_surface
from tests.cbf.cbf_fixtures import (
    box_sdf,
    box_tsdf,
    brute_force_h,
    crossing,
    field,
    reference_surface,
)

DEFAULT = CbfSettings()
GEOMETRIC = CbfSettings(mode="geometric")
# smaller cutoff and bias keep the grids of the property tests small
SMALL = CbfSettings(cutoff=0.6, bias=0.3, margin=1.1)
CELL = DEFAULT.resolution

# (settings, E[v], s, level, expected distance from the surface, m)
CONTOURS = [
    pytest.param(DEFAULT, 1.0, 1, 0.0, 0.40, id="zero-static-consistent"),
    pytest.param(DEFAULT, 1.0, 0, 0.0, 0.65, id="zero-dynamic"),
    pytest.param(DEFAULT, 0.5, 1, 0.0, 0.65, id="zero-half-consistent"),
    pytest.param(DEFAULT, 1.0, 1, DEFAULT.cutoff, 1.00, id="cutoff-static-consistent"),
    pytest.param(GEOMETRIC, 0.3, 0, 0.0, 0.90, id="zero-geometric"),
    pytest.param(GEOMETRIC, 0.3, 0, GEOMETRIC.cutoff, 2.70, id="cutoff-geometric"),
]

# (box centre, voxel size, voxel lattice offset, heading)
PLACEMENTS = [
    pytest.param((0.0, 0.0), 0.05, (0.0, 0.0, 0.0), 0.0, id="aligned"),
    pytest.param((0.0123, -0.0311), 0.05, (0.013, 0.021, 0.0), 0.0, id="offset"),
    pytest.param((0.2, 0.1), 0.04, (0.0, 0.0, 0.0), 0.0, id="voxel-4cm"),
    pytest.param((-0.3, 0.45), 0.05, (0.01, 0.0, 0.0), 0.4, id="rotated"),
]


def _rot(heading: float, v: tuple[float, float]) -> np.ndarray:
    c, s = math.cos(heading), math.sin(heading)
    return np.array([c * v[0] - s * v[1], s * v[0] + c * v[1]])


@pytest.mark.parametrize(("center", "voxel", "offset", "heading"), PLACEMENTS)
@pytest.mark.parametrize(("cfg", "ev", "s", "level", "expected"), CONTOURS)
def test_contour_distance_from_surface(
    cfg: CbfSettings,
    ev: float,
    s: int,
    level: float,
    expected: float,
    center: tuple[float, float],
    voxel: float,
    offset: tuple[float, float, float],
    heading: float,
) -> None:
    half = (0.5, 0.3)
    obj = box_tsdf(
        center,
        half,
        consistency=ev,
        stationarity=s,
        voxel=voxel,
        origin_offset=offset,
        heading=heading,
    )
    f = field(build_grid([obj], cfg))
    c = np.asarray(center)
    # from the middle of the +x face, the middle of the -y face, and a corner (diagonal)
    rays = [((half[0], 0.0), (1.0, 0.0)), ((0.0, -half[1]), (0.0, -1.0)), (half, (1.0, 1.0))]
    for local_start, local_dir in rays:
        start = c + _rot(heading, local_start)
        distance = crossing(f, tuple(start), tuple(_rot(heading, local_dir)), level)
        tolerance = CELL
        if level == cfg.cutoff and local_start == half:
            # h is clipped at the cutoff, and its bilinear interpolant reaches the cutoff
            # only where all four surrounding cells have: up to one cell diagonal late
            # along a diagonal ray
            tolerance = CELL * math.sqrt(2)
        assert abs(distance - expected) <= tolerance + 1e-3, (local_start, distance)


def test_contours_are_measured_from_the_zero_level_band() -> None:
    """Aligned box: the band edge is a cell centre at exactly theta_zero, so 0.40 m holds."""
    f = field(build_grid([box_tsdf((0.0, 0.0), (0.5, 0.3))], DEFAULT))
    assert crossing(f, (0.5, 0.0), (1.0, 0.0), 0.0) == pytest.approx(0.40, abs=2e-3)
    assert crossing(f, (0.5, 0.0), (1.0, 0.0), DEFAULT.cutoff) == pytest.approx(1.00, abs=2e-3)


@pytest.mark.parametrize("observed_depth", [None, 0.2], ids=["observed", "hollow-unobserved"])
@pytest.mark.parametrize("cfg", [DEFAULT, GEOMETRIC], ids=["semantic", "geometric"])
def test_inside_of_a_large_object_is_unsafe(cfg: CbfSettings, observed_depth: float | None) -> None:
    # 2.4 m x 1.6 m: the centre is 0.8 m deep, far beyond the 0.3 m truncation
    obj = box_tsdf((0.3, -0.2), (1.2, 0.8), heading=0.25, observed_depth=observed_depth)
    r = build_grid([obj], cfg)
    ny, nx = r.h.shape
    X, Y = np.meshgrid(
        r.origin[0] + np.arange(nx) * r.resolution, r.origin[1] + np.arange(ny) * r.resolution
    )
    pts = np.stack([X, Y, np.full_like(X, 0.4)], axis=-1)
    inside = box_sdf(pts, np.array([0.3, -0.2, 0.4]), np.array([1.2, 0.8, 0.4]), 0.25) < 0
    assert inside.sum() > 1000
    _, bias = object_slope_bias(obj, cfg)
    np.testing.assert_allclose(r.h[inside], -bias, atol=1e-6)
    assert np.all(r.object_id[inside] == obj.id)


def test_object_id_names_the_nearest_object_and_minus_one_at_cutoff() -> None:
    a = box_tsdf((-2.0, 0.0), (0.3, 0.3), object_id=7, consistency=0.9, stationarity=1)
    b = box_tsdf((2.0, 0.5), (0.4, 0.2), object_id=11, consistency=0.6, stationarity=0)
    r = build_grid([a, b], DEFAULT)
    f = field(r)

    def id_at(x: float, y: float) -> int:
        ix = round((x - r.origin[0]) / r.resolution)
        iy = round((y - r.origin[1]) / r.resolution)
        return int(r.object_id[iy, ix])

    assert id_at(-2.0, 0.0) == 7
    assert id_at(-1.4, 0.0) == 7
    assert id_at(2.0, 0.5) == 11
    assert id_at(1.2, 0.5) == 11
    assert id_at(0.0, 4.0) == -1
    at_cutoff = r.object_id == -1
    assert np.all(r.h[at_cutoff] == np.float32(DEFAULT.cutoff))
    assert np.all(r.h[~at_cutoff] < DEFAULT.cutoff)
    # the dynamic, less consistent object b pushes its zero contour out to
    # 0.15 + 2 * 0.75 / (3 * 0.6) = 0.983 m; the static one sits at 0.15 + 0.75 / 2.7 = 0.428 m
    assert crossing(f, (2.4, 0.5), (1.0, 0.0), 0.0) == pytest.approx(0.983, abs=CELL)
    assert crossing(f, (-1.7, 0.0), (1.0, 0.0), 0.0) == pytest.approx(0.428, abs=CELL)


def test_grid_extent_origin_and_params() -> None:
    obj = box_tsdf((1.013, -0.52), (0.4, 0.25), voxel=0.04)
    r = build_grid([obj], DEFAULT)
    origin, nx, ny = grid_geometry([obj], DEFAULT)
    assert r.h.shape == (ny, nx) == r.object_id.shape
    assert r.h.dtype == np.float32 and r.object_id.dtype == np.int32
    np.testing.assert_array_equal(r.origin, origin)
    k = r.origin / DEFAULT.resolution
    np.testing.assert_allclose(k, np.round(k), atol=1e-9)
    nvx, nvy, _ = obj.distance.shape
    x_lo, y_lo = obj.origin[0], obj.origin[1]
    x_hi, y_hi = x_lo + (nvx - 1) * obj.voxel_size, y_lo + (nvy - 1) * obj.voxel_size
    assert r.origin[0] <= x_lo - DEFAULT.margin < r.origin[0] + r.resolution
    assert r.origin[1] <= y_lo - DEFAULT.margin < r.origin[1] + r.resolution
    x_end = r.origin[0] + (nx - 1) * r.resolution
    y_end = r.origin[1] + (ny - 1) * r.resolution
    assert x_end - r.resolution < x_hi + DEFAULT.margin <= x_end
    assert y_end - r.resolution < y_hi + DEFAULT.margin <= y_end
    # the whole border is at the cutoff: the margin holds the cutoff contour
    border = np.concatenate([r.h[0], r.h[-1], r.h[:, 0], r.h[:, -1]])
    assert np.all(border == np.float32(DEFAULT.cutoff))
    assert r.mode == "semantic"
    assert r.params == {
        "theta_z": 1.0,
        "theta_zero": 0.15,
        "cutoff": 1.8,
        "bias": 0.75,
        "lambda_c": 3.0,
        "lambda_s": 2.0,
    }


def test_empty_library_is_one_cell_at_cutoff() -> None:
    r = build_grid([], DEFAULT)
    assert r.h.shape == (1, 1)
    assert float(r.h[0, 0]) == pytest.approx(DEFAULT.cutoff)
    assert int(r.object_id[0, 0]) == -1


def test_objects_outside_the_height_band_and_unobserved_objects_leave_h_at_cutoff() -> None:
    shelf = box_tsdf((0.0, 0.0), (0.5, 0.5), height=0.4, z_bottom=1.3, object_id=1)
    unseen = dataclasses.replace(
        box_tsdf((3.0, 0.0), (0.5, 0.5), object_id=2),
        weight=np.zeros_like(box_tsdf((3.0, 0.0), (0.5, 0.5)).weight),
    )
    r = build_grid([shelf, unseen], DEFAULT)
    assert np.all(r.h == np.float32(DEFAULT.cutoff))
    assert np.all(r.object_id == -1)
    # a band reaching just above the shelf's bottom brings it back
    tall = CbfSettings(theta_z=1.5)
    assert build_grid([shelf], tall).h.min() == pytest.approx(-tall.bias)


def test_partially_unobserved_voxels_are_ignored() -> None:
    """Unobserved voxels neither add surface nor hide it."""
    obj = box_tsdf((0.0, 0.0), (0.5, 0.3))
    weight = obj.weight.copy()
    distance = obj.distance.copy()
    x = obj.origin[0] + np.arange(distance.shape[0]) * obj.voxel_size
    far = x > 0.8
    # garbage the far side and mark it unobserved: the result must not change
    distance[far] = 0.0
    weight[far] = 0.0
    masked = dataclasses.replace(obj, distance=distance, weight=weight)
    r0, r1 = build_grid([obj], DEFAULT), build_grid([masked], DEFAULT)
    np.testing.assert_array_equal(r0.h, r1.h)


Box = tuple[np.ndarray, np.ndarray, float]  # centre (3,), half extents (3,), heading


def _boxes(draw: st.DrawFn, max_objects: int = 4) -> tuple[list[CbfObject], list[Box]]:
    n = draw(st.integers(1, max_objects))
    objs, boxes = [], []
    for i in range(n):
        center = (draw(st.floats(-1.2, 1.2)), draw(st.floats(-1.2, 1.2)))
        half = (draw(st.floats(0.1, 0.6)), draw(st.floats(0.1, 0.6)))
        height = draw(st.floats(0.2, 1.2))
        heading = draw(st.floats(-math.pi, math.pi))
        objs.append(
            box_tsdf(
                center,
                half,
                height=height,
                object_id=10 + i,
                consistency=draw(st.sampled_from([0.05, 0.4, 0.7, 1.0]) | st.floats(0.0, 1.0)),
                stationarity=draw(st.integers(0, 1)),
                heading=heading,
                voxel=draw(st.sampled_from([0.03, 0.04, 0.05])),
                origin_offset=(draw(st.floats(0, 0.05)), draw(st.floats(0, 0.05)), 0.0),
                observed_depth=draw(st.sampled_from([None, 0.2])),
            )
        )
        boxes.append((np.array([*center, height / 2]), np.array([*half, height / 2]), heading))
    return objs, boxes


def _library(draw: st.DrawFn) -> list[CbfObject]:
    return _boxes(draw)[0]


libraries = st.composite(_library)
box_libraries = st.composite(_boxes)


@settings(max_examples=12, deadline=None)
@given(objs=libraries(), mode=st.sampled_from(["semantic", "geometric"]))
def test_matches_brute_force_minimum_over_surface_cells(objs: list[CbfObject], mode: str) -> None:
    cfg = SMALL.model_copy(update={"mode": mode, "resolution": 0.1})
    r = build_grid(objs, cfg)
    h_bf, terms = brute_force_h(objs, cfg)
    np.testing.assert_allclose(r.h, h_bf.astype(np.float32), rtol=0, atol=1e-6)
    term_of = dict(terms)
    attributed = r.object_id >= 0
    assert np.all(r.h[~attributed] == np.float32(cfg.cutoff))
    for oid in np.unique(r.object_id[attributed]):
        sel = r.object_id == oid
        np.testing.assert_allclose(r.h[sel], term_of[int(oid)][sel], rtol=0, atol=1e-5)


def test_matches_brute_force_at_default_settings() -> None:
    """Full-size case: 5 cm cells, paper parameters, a nearly inconsistent object whose
    window is the whole grid, and two objects sharing slope and bias (one transform)."""
    objs = [
        box_tsdf((0.0, 0.0), (0.4, 0.3), object_id=1, consistency=0.8, stationarity=1),
        box_tsdf(
            (1.5, 0.2),
            (0.2, 0.5),
            object_id=2,
            consistency=0.8,
            stationarity=1,
            voxel=0.04,
            heading=0.7,
        ),
        box_tsdf(
            (-0.5, 1.4),
            (0.3, 0.3),
            object_id=3,
            consistency=0.1,
            stationarity=0,
            origin_offset=(0.02, 0.01, 0.0),
        ),
    ]
    r = build_grid(objs, DEFAULT)
    h_bf, _ = brute_force_h(objs, DEFAULT)
    np.testing.assert_allclose(r.h, h_bf.astype(np.float32), rtol=0, atol=1e-6)


@settings(max_examples=15, deadline=None)
@given(objs=libraries(), dropout=st.sampled_from([0.0, 0.3, 0.8]), seed=st.integers(0, 2**16))
def test_zero_level_set_matches_reference_sampler(
    objs: list[CbfObject], dropout: float, seed: int
) -> None:
    """The core's sampling equals map_coordinates of weight-masked distances + fill_holes,
    also with scattered unobserved voxels."""
    rng = np.random.default_rng(seed)
    objs = [
        dataclasses.replace(o, weight=o.weight * (rng.random(o.weight.shape) >= dropout))
        for o in objs
    ]
    origin, nx, ny = grid_geometry(objs, SMALL)
    for obj in objs:
        ref = reference_surface(obj, SMALL, origin, nx, ny)
        win = sample_surface(obj, SMALL, origin, nx, ny)
        got = np.zeros((ny, nx), dtype=bool)
        if win is not None:
            my, mx = win.mask.shape
            got[win.iy0 : win.iy0 + my, win.ix0 : win.ix0 + mx] = win.mask
        np.testing.assert_array_equal(got, ref)


@settings(max_examples=12, deadline=None)
@given(objs=libraries(), mode=st.sampled_from(["semantic", "geometric"]))
def test_h_is_lipschitz_with_the_largest_slope(objs: list[CbfObject], mode: str) -> None:
    cfg = SMALL.model_copy(update={"mode": mode})
    r = build_grid(objs, cfg)
    L = max(object_slope_bias(o, cfg)[0] for o in objs)
    h = r.h.astype(np.float64)
    res = r.resolution
    tol = 1e-5
    assert np.all(np.abs(np.diff(h, axis=1)) <= L * res + tol)
    assert np.all(np.abs(np.diff(h, axis=0)) <= L * res + tol)
    assert np.all(np.abs(h[1:, 1:] - h[:-1, :-1]) <= L * res * math.sqrt(2) + tol)
    # and between arbitrary cell pairs
    rng = np.random.default_rng(0)
    ny, nx = h.shape
    a = rng.integers(0, [ny, nx], size=(2000, 2))
    b = rng.integers(0, [ny, nx], size=(2000, 2))
    dist = np.linalg.norm((a - b) * res, axis=1)
    assert np.all(np.abs(h[a[:, 0], a[:, 1]] - h[b[:, 0], b[:, 1]]) <= L * dist + tol)


@settings(max_examples=12, deadline=None)
@given(lib=box_libraries(), mode=st.sampled_from(["semantic", "geometric"]))
def test_h_is_negative_inside_every_object(
    lib: tuple[list[CbfObject], list[Box]], mode: str
) -> None:
    objs, boxes = lib
    cfg = SMALL.model_copy(update={"mode": mode})
    r = build_grid(objs, cfg)
    ny, nx = r.h.shape
    X, Y = np.meshgrid(
        r.origin[0] + np.arange(nx) * r.resolution, r.origin[1] + np.arange(ny) * r.resolution
    )
    for center, half, heading in boxes:
        z = np.full_like(X, center[2])
        inside = box_sdf(np.stack([X, Y, z], axis=-1), center, half, heading) < 0
        assert np.all(r.h[inside] < 0)


@settings(max_examples=12, deadline=None)
@given(objs=libraries(), data=st.data())
def test_lowering_consistency_never_shrinks_the_unsafe_region(
    objs: list[CbfObject], data: st.DataObject
) -> None:
    k = data.draw(st.integers(0, len(objs) - 1))
    factor = data.draw(st.floats(0.0, 0.99))
    lowered = list(objs)
    lowered[k] = dataclasses.replace(objs[k], consistency=objs[k].consistency * factor)
    before = build_grid(objs, SMALL)
    after = build_grid(lowered, SMALL)
    assert np.all(after.h <= before.h)
    unsafe_before = before.h < 0
    assert np.all(after.h[unsafe_before] < 0)
    mine = before.object_id == objs[k].id
    assert np.all(after.h[mine & unsafe_before] < 0)


# ---- validation -------------------------------------------------------------------


def _good() -> CbfObject:
    return box_tsdf((0.0, 0.0), (0.3, 0.3), object_id=5)


def _nan_distance() -> CbfObject:
    o = _good()
    d = o.distance.copy()
    d[3, 4, 5] = np.nan
    return dataclasses.replace(o, distance=d)


BAD = [
    pytest.param(
        lambda: dataclasses.replace(_good(), weight=_good().weight[:-1]),
        "weight shape",
        id="shape-mismatch",
    ),
    pytest.param(_nan_distance, "distance contains NaN", id="nan-distance"),
    pytest.param(
        lambda: dataclasses.replace(
            _good(), distance=_good().distance[:, :, 0], weight=_good().weight[:, :, 0]
        ),
        "distance must be 3-D",
        id="2d-distance",
    ),
    pytest.param(
        lambda: dataclasses.replace(_good(), voxel_size=-0.05), "voxel_size", id="negative-voxel"
    ),
    pytest.param(
        lambda: dataclasses.replace(_good(), voxel_size=5.0), "voxel_size", id="absurd-voxel"
    ),
    pytest.param(
        lambda: dataclasses.replace(_good(), consistency=1.5),
        "consistency",
        id="consistency-above-one",
    ),
    pytest.param(
        lambda: dataclasses.replace(_good(), consistency=float("nan")),
        "consistency",
        id="consistency-nan",
    ),
    pytest.param(
        lambda: dataclasses.replace(_good(), stationarity=2), "stationarity", id="stationarity"
    ),
    pytest.param(
        lambda: dataclasses.replace(_good(), origin=np.array([0.0, np.inf, 0.0])),
        "origin",
        id="origin-inf",
    ),
    pytest.param(
        lambda: dataclasses.replace(_good(), weight=-_good().weight), "weight", id="negative-weight"
    ),
    pytest.param(
        lambda: dataclasses.replace(_good(), origin=np.array([1e4, 0.0, 0.0])),
        "max_cells",
        id="absurd-extent",
    ),
]


@pytest.mark.parametrize(("make_bad", "field_name"), BAD)
def test_bad_objects_are_rejected_naming_object_and_field(make_bad, field_name: str) -> None:  # type: ignore[no-untyped-def]
    library = [box_tsdf((2.0, 0.0), (0.3, 0.3), object_id=1), make_bad()]
    with pytest.raises(CbfError, match=field_name) as err:
        validate_library(library, DEFAULT)
    if field_name != "max_cells":
        assert "objects[1] (id 5)" in str(err.value)
    with pytest.raises(CbfError, match=field_name):
        build_grid(library, DEFAULT)


def test_duplicate_ids_and_too_many_voxels_are_rejected() -> None:
    with pytest.raises(CbfError, match=r"objects\[1\].*duplicates objects\[0\]"):
        validate_library([_good(), _good()], DEFAULT)
    with pytest.raises(CbfError, match="max_object_voxels"):
        validate_library([_good()], CbfSettings(max_object_voxels=1000))


def test_settings_reject_a_margin_that_cannot_hold_the_cutoff_contour() -> None:
    with pytest.raises(ValidationError, match="margin"):
        CbfSettings(margin=2.0)
    with pytest.raises(ValidationError, match="extra"):
        CbfSettings(theta_cutoff=1.0)  # type: ignore[call-arg]
    with pytest.raises(ValidationError, match="mode"):
        CbfSettings.model_validate({"mode": "fancy"})
