"""The cbf service's bus shell on a fake bus: grids per library, rejection, live settings."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Iterator
from typing import Any

import numpy as np
import pytest

from schemas.codec import decode, encode
from schemas.keys import CBF_GRID, OBJECTS
from schemas.library import key_library
from schemas.messages import (
    CbfGrid,
    GaussBetaState,
    MappedObject,
    ObjectLibrary,
    ObjectLibraryDelta,
    Tsdf,
)
from services.cbf.builder import GridBuilder
from services.cbf.compose import build_grid
from services.cbf.config import CbfSettings
from services.cbf.node import CbfNode
from services.cbf.objects import CbfObject
from services.foundation.grid_field import GridField
from tests.cbf.cbf_fixtures import box_tsdf, crossing
from tests.node_harness import NodeHarness
from tests.util import wait_for

DEFAULT = CbfSettings()
CELL = DEFAULT.resolution


def two_boxes() -> list[CbfObject]:
    """Box 3: 1.0 m x 0.6 m at the origin, E[v] = 1, s = 1 (its +x face at x = 0.5);
    box 7: 0.6 m square at (-2.5, 1.0), E[v] = 0.5, s = 0, well away from +x of box 3."""
    return [
        box_tsdf((0.0, 0.0), (0.5, 0.3), object_id=3, consistency=1.0, stationarity=1),
        box_tsdf((-2.5, 1.0), (0.3, 0.3), object_id=7, consistency=0.5, stationarity=0),
    ]


def library_message(
    objects: list[CbfObject], stamp: float = 0.0, frame_seq: int = -1
) -> ObjectLibraryDelta:
    """An ObjectLibrary/2 key library carrying the given TSDFs (the other fields plausible
    fillers), as a mapper sends it."""
    return key_library(full_library(objects, stamp, frame_seq), "test-mapper")


def full_library(
    objects: list[CbfObject], stamp: float = 0.0, frame_seq: int = -1
) -> ObjectLibrary:
    """The ObjectLibrary/1 carrying the given TSDFs."""
    return ObjectLibrary(
        stamp=stamp,
        frame_seq=frame_seq,
        objects=[
            MappedObject(
                id=o.id,
                class_name="drawer_static" if o.stationarity else "drawer_wheeled",
                stationarity=1 if o.stationarity else 0,
                position=[float(o.origin[0]), float(o.origin[1]), 0.4],
                heading=0.0,
                consistency=o.consistency,
                state=GaussBetaState(mu=0.0, sigma=0.05, alpha=9.0, beta=1.0),
                n_observations=12,
                last_seen=stamp,
                tsdf=Tsdf(
                    origin=[float(c) for c in o.origin],
                    voxel_size=o.voxel_size,
                    distance=o.distance,
                    weight=o.weight,
                ),
            )
            for o in objects
        ],
    )


def zero_contour_from_face(grid: CbfGrid) -> float:
    """Distance from box 3's +x face (0.5, 0) along +x to h = 0, m."""
    return crossing(GridField(grid.origin, grid.resolution, grid.h), (0.5, 0.0), (1.0, 0.0), 0.0)


class Harness(NodeHarness[CbfNode]):
    """A cbf node on the fake hub, with a fake mapper and a fake dashboard."""

    def __init__(self, settings: CbfSettings = DEFAULT) -> None:
        super().__init__("cbf", lambda bus: CbfNode(bus, settings))
        self.grids = self.peer("dashboard").queue(CBF_GRID, maxlen=100)

    def send(self, objects: list[CbfObject], stamp: float, frame_seq: int) -> ObjectLibraryDelta:
        return self.publish("mapper", OBJECTS, library_message(objects, stamp, frame_seq))

    def grid(self, what: str = "grid") -> CbfGrid:
        return wait_for(self.grids.take, 10.0, what)


@pytest.fixture
def harness() -> Iterator[Harness]:
    with Harness() as h:
        yield h


def test_library_in_grid_out_matches_the_core(harness: Harness) -> None:
    objects = two_boxes()
    harness.send(objects, 0.2, 0)  # seq 0
    assert harness.grid("grid of library 0").library_seq == 0
    sent = harness.send(objects, 1.4, 7)  # seq 1
    grid = harness.grid("grid of library 1")
    expected = build_grid(objects, DEFAULT)
    assert grid.source == "cbf" and grid.schema_ == "CbfGrid/2"
    assert (grid.stamp, grid.frame_seq, grid.library_seq) == (1.4, 7, sent.seq)
    assert grid.mode == "semantic"
    np.testing.assert_array_equal(grid.h, expected.h)
    np.testing.assert_array_equal(grid.object_id, expected.object_id)
    np.testing.assert_array_equal(grid.origin, expected.origin)
    assert grid.resolution == expected.resolution == 0.05
    assert grid.params.model_dump() == expected.params
    assert set(np.unique(grid.object_id).tolist()) == {-1, 3, 7}
    # docs/math.md: zero contour 0.40 m from the face of a consistent static object
    assert zero_contour_from_face(grid) == pytest.approx(0.40, abs=CELL)
    assert harness.counter("grids_published") == harness.counter("grids_built") >= 1
    assert harness.counter("build_us_last") > 0 and harness.counter("build_us_avg") > 0
    assert harness.counter("libraries_rejected") == 0 and harness.counter("errors") == 0
    assert harness.state == "running"


def _far_apart(objs: list[CbfObject]) -> list[CbfObject]:
    # 300 m apart on both axes: 6000 x 6000 cells at 5 cm, over max_cells = 4e6
    return [objs[0], box_tsdf((300.0, 300.0), (0.3, 0.3), object_id=7)]


def _duplicate_ids(objs: list[CbfObject]) -> list[CbfObject]:
    return [objs[0], dataclasses.replace(objs[1], id=objs[0].id)]


def _huge_voxels(objs: list[CbfObject]) -> list[CbfObject]:
    return [objs[0], dataclasses.replace(objs[1], voxel_size=1.5)]


def _empty_tsdf(objs: list[CbfObject]) -> list[CbfObject]:
    empty = np.zeros((0, 4, 4), dtype=np.float32)
    return [objs[0], dataclasses.replace(objs[1], distance=empty, weight=empty)]


def _negative_weight(objs: list[CbfObject]) -> list[CbfObject]:
    w = objs[1].weight.copy()
    w[3, 3, 3] = -1.0
    return [objs[0], dataclasses.replace(objs[1], weight=w)]


# libraries the codec lets through but the core rejects, with a word of the reason
BAD_LIBRARIES = [
    pytest.param(_far_apart, "max_cells", id="absurd-extent"),
    pytest.param(_duplicate_ids, "duplicates", id="duplicate-ids"),
    pytest.param(_huge_voxels, "voxel_size", id="huge-voxels"),
    pytest.param(_empty_tsdf, "empty", id="empty-tsdf"),
    pytest.param(_negative_weight, "weight", id="negative-weight"),
]


@pytest.mark.parametrize(("make_bad", "reason"), BAD_LIBRARIES)
def test_rejected_library_republishes_the_last_good_grid(
    harness: Harness, make_bad: Callable[[list[CbfObject]], list[CbfObject]], reason: str
) -> None:
    good = two_boxes()
    bad = library_message(make_bad(good), 2.2, 11)
    decode(encode(bad), ObjectLibraryDelta)  # the wire lets it through: only the core objects

    harness.send(good, 2.0, 10)
    g0 = harness.grid("good grid")
    harness.publish("mapper", OBJECTS, bad)
    g1 = harness.grid("re-published grid")
    assert (g1.stamp, g1.frame_seq) == (2.2, 11)  # the lockstep loop keeps flowing
    assert g1.library_seq == g0.library_seq == 0  # ... and a reader can tell it is old:
    assert (g1.library_stamp, g1.library_frame_seq) == (2.0, 10)  # the data it was built from
    assert g1.library_source == "mapper"
    assert g0.degraded is None
    assert g1.degraded is not None and "library seq 1 rejected" in g1.degraded
    assert reason in g1.degraded
    assert g1.seq == g0.seq + 1
    np.testing.assert_array_equal(g1.h, g0.h)
    np.testing.assert_array_equal(g1.object_id, g0.object_id)
    assert harness.counter("libraries_rejected") == 1
    assert harness.counter("grids_republished") == 1
    assert harness.counter("grids_published") == 2 and harness.counter("grids_built") == 1
    assert harness.counter("rejected") == 0  # not a wire rejection
    last_error = harness.bus.status.last_error
    assert last_error is not None and "library seq 1" in last_error and reason in last_error
    assert harness.state == "degraded"

    harness.send(good, 2.4, 12)
    g2 = harness.grid("grid of the next good library")
    assert (g2.frame_seq, g2.library_seq) == (12, 2)
    assert (g2.library_stamp, g2.library_frame_seq, g2.degraded) == (2.4, 12, None)
    assert harness.state == "running"


def test_the_grid_carries_the_librarys_map_stamp_not_its_header(harness: Harness) -> None:
    """The mapper rejected observations since t = 1.0: its library answers frame 12 at
    t = 2.4 but its content is from t = 1.0; the grid says so (the controller's map age)."""
    lib = library_message(two_boxes(), 2.4, 12).model_copy(update={"map_stamp": 1.0})
    harness.publish("mapper", OBJECTS, lib)
    g = harness.grid()
    assert (g.stamp, g.frame_seq, g.library_stamp, g.library_frame_seq) == (2.4, 12, 1.0, 12)
    assert g.degraded is None


def test_settings_rebuild_after_a_rejected_library_stays_degraded(harness: Harness) -> None:
    """A live update rebuilds the last good library; the newest one is still the rejected
    one, so the rebuilt grid must still say it is not built from it."""
    harness.send(two_boxes(), 2.0, 10)
    harness.grid("good grid")
    harness.send(_duplicate_ids(two_boxes()), 2.2, 11)
    assert harness.grid("re-published grid").degraded is not None
    harness.update({"bias": 0.45})
    g = harness.grid("rebuilt grid")
    assert (g.frame_seq, g.library_frame_seq, g.library_stamp) == (11, 10, 2.0)
    assert g.degraded is not None and "library seq 1 rejected" in g.degraded


def test_rejected_library_before_any_good_one_publishes_nothing(harness: Harness) -> None:
    harness.send(_duplicate_ids(two_boxes()), 0.2, 1)
    wait_for(lambda: harness.counter("libraries_rejected") == 1, 10.0, "the rejection")
    harness.send(two_boxes(), 0.4, 2)
    # the node handles libraries in order: a grid for the bad one would come first
    g = harness.grid("grid of the good library")
    assert (g.frame_seq, g.library_seq) == (2, 1)
    assert len(harness.grids) == 0
    assert harness.counter("grids_published") == 1 and harness.counter("grids_republished") == 0


def test_unexpected_build_failure_is_counted_and_the_loop_goes_on(
    harness: Harness, monkeypatch: pytest.MonkeyPatch
) -> None:
    harness.send(two_boxes(), 0.2, 1)
    g0 = harness.grid()
    real = GridBuilder.build
    calls: list[int] = []

    def flaky(self: GridBuilder, objects: list[CbfObject], settings: CbfSettings) -> Any:
        calls.append(1)
        if len(calls) == 1:
            raise RuntimeError("boom")
        return real(self, objects, settings)

    monkeypatch.setattr("services.cbf.node.GridBuilder.build", flaky)
    harness.send(two_boxes(), 0.4, 2)
    g1 = harness.grid("re-published grid after the failure")
    assert (g1.frame_seq, g1.library_seq) == (2, g0.library_seq)
    assert g1.degraded is not None and "build failed: RuntimeError: boom" in g1.degraded
    assert harness.counter("errors") == 1
    assert "RuntimeError: boom" in (harness.bus.status.last_error or "")
    harness.send(two_boxes(), 0.6, 3)
    g2 = harness.grid("grid after recovery")
    assert (g2.frame_seq, g2.library_seq) == (3, 2)
    assert harness.thread.is_alive()


# accepted updates: (values, expected zero contour from box 3's face, m)
ACCEPTED = [
    pytest.param({"mode": "geometric"}, 0.90, id="geometric"),  # theta_zero + b
    pytest.param({"lambda_c": 1.5}, 0.65, id="lambda_c"),  # theta_zero + b / lambda_c
    pytest.param({"bias": 0.45}, 0.30, id="bias"),
    pytest.param({"cutoff": 2.5, "margin": 3.5}, 0.40, id="cutoff-with-margin"),
    pytest.param({"resolution": 0.1}, 0.40, id="resolution"),
]


@pytest.mark.parametrize(("values", "contour"), ACCEPTED)
def test_settings_update_rebuilds_the_last_library_at_once(
    harness: Harness, values: dict[str, Any], contour: float
) -> None:
    objects = two_boxes()
    harness.send(objects, 3.0, 15)
    g0 = harness.grid()
    harness.update(values)
    g1 = harness.grid("rebuilt grid, without a new library")
    new = DEFAULT.model_copy(update=values)
    expected = build_grid(objects, new)
    assert (g1.stamp, g1.frame_seq, g1.library_seq) == (3.0, 15, g0.library_seq)
    assert g1.mode == new.mode and g1.params.model_dump() == expected.params
    assert g1.resolution == new.resolution
    np.testing.assert_array_equal(g1.h, expected.h)
    assert zero_contour_from_face(g1) == pytest.approx(contour, abs=new.resolution)
    assert float(g1.h.max()) == pytest.approx(new.cutoff)
    assert harness.counter("settings_applied") == 1 and harness.counter("settings_rejected") == 0
    assert harness.node.settings == new
    if values == {"mode": "geometric"}:

        def unsafe_m2(g: CbfGrid, oid: int) -> float:
            return float(((g.h < 0) & (g.object_id == oid)).sum()) * g.resolution**2

        def grown_box_m2(r: float) -> tuple[float, float]:
            """Area and perimeter of box 3 (1.0 m x 0.6 m) grown by r, m^2 and m."""
            return 0.6 + 2 * r * 1.6 + math.pi * r**2, 2 * 1.6 + 2 * math.pi * r

        # box 3 (E[v] = 1, s = 1): the unsafe band widens from 0.40 m to 0.90 m, area
        # 2.38 -> 6.03 m^2, each to within one cell along its perimeter; box 7
        # (E[v] = 0.5, s = 0) is the other way round, 1.15 m -> 0.90 m
        for g, r in ((g0, 0.40), (g1, 0.90)):
            area, perimeter = grown_box_m2(r)
            assert abs(unsafe_m2(g, 3) - area) <= perimeter * CELL
        assert unsafe_m2(g1, 3) > 2.4 * unsafe_m2(g0, 3)
        assert unsafe_m2(g1, 7) < unsafe_m2(g0, 7)
    harness.send(objects, 3.2, 16)
    g2 = harness.grid("grid of the next library, new settings")
    assert g2.mode == new.mode and g2.library_seq == 1
    np.testing.assert_array_equal(g2.h, expected.h)


def test_settings_before_any_library_apply_to_the_first_grid(harness: Harness) -> None:
    harness.update({"mode": "geometric"})
    wait_for(lambda: harness.counter("settings_applied") == 1, 10.0, "the update")
    harness.send(two_boxes(), 0.2, 1)
    g = harness.grid()
    assert g.mode == "geometric" and g.library_seq == 0
    assert zero_contour_from_face(g) == pytest.approx(0.90, abs=CELL)
    assert harness.counter("grids_published") == 1


# rejected updates: (values, target service, a word of the reason)
REJECTED = [
    pytest.param({"lambda_c": -1.0}, "cbf", "lambda_c", id="negative-lambda_c"),
    pytest.param({"mode": "geometric", "lambda_c": -1.0}, "cbf", "lambda_c", id="all-or-nothing"),
    pytest.param({"mode": "bogus"}, "cbf", "mode", id="unknown-mode"),
    pytest.param({"gamma_bar": 0.1}, "cbf", "gamma_bar", id="unknown-key"),
    pytest.param({"bias": True}, "cbf", "bias", id="bool-is-not-a-number"),
    pytest.param({"cutoff": 2.5}, "cbf", "margin", id="margin-too-small"),
    pytest.param({"resolution": 0.001}, "cbf", "max_cells", id="library-too-large"),
    pytest.param({"mode": "geometric"}, "mapper", "service", id="other-service"),
]


@pytest.mark.parametrize(("values", "service", "reason"), REJECTED)
def test_rejected_settings_update_changes_nothing(
    harness: Harness, values: dict[str, Any], service: str, reason: str
) -> None:
    objects = two_boxes()
    harness.send(objects, 1.0, 5)
    g0 = harness.grid()
    harness.update(values, service)
    wait_for(lambda: harness.counter("settings_rejected") == 1, 10.0, "the rejection")
    assert harness.node.settings == DEFAULT
    assert harness.counter("settings_applied") == 0
    last_error = harness.bus.status.last_error
    assert last_error is not None and reason in last_error
    harness.send(objects, 1.2, 6)
    # nothing was published for the rejected update: the next grid is the new library's
    g1 = harness.grid()
    assert (g1.frame_seq, g1.library_seq) == (6, 1)
    assert g1.mode == "semantic" and g1.params.model_dump() == build_grid(objects, DEFAULT).params
    np.testing.assert_array_equal(g1.h, g0.h)
    assert harness.counter("grids_published") == 2
