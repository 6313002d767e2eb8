"""The cbf service as a real process on a zenoh router: library in, grid out, settings."""

from __future__ import annotations

import numpy as np
import pytest

from schemas.messages import CbfGrid, ObjectLibraryDelta, SettingsUpdate
from services.bus import Bus
from services.cbf.compose import build_grid
from services.cbf.config import CbfSettings
from services.foundation.grid_field import GridField
from tests.cbf.cbf_fixtures import CbfOnTheBus
from tests.cbf.test_cbf_node import library_message, two_boxes, zero_contour_from_face
from tests.conftest import Procs
from tests.util import wait_for

CELL = CbfSettings().resolution


def test_service_builds_grids_from_libraries_on_the_bus(
    router: str, test_bus: Bus, procs: Procs
) -> None:
    cbf = CbfOnTheBus(test_bus)
    grids, status, libraries, updates = cbf.grids, cbf.status, cbf.libraries, cbf.updates
    cbf.start(procs, router)

    objects = two_boxes()
    frame = iter(range(10_000))
    sent: dict[int, ObjectLibraryDelta] = {}

    def publish() -> ObjectLibraryDelta:
        n = next(frame)
        lib = libraries.put(library_message(objects, stamp=0.2 * n, frame_seq=n))
        sent[lib.seq] = lib
        return lib

    def first_grid() -> CbfGrid | None:
        publish()
        return grids.take()

    # subscriptions propagate asynchronously: re-publish until the first grid comes back
    grid = wait_for(first_grid, 15.0, "the first grid", interval=0.2)
    lib = sent[grid.library_seq]
    assert (grid.stamp, grid.frame_seq) == (lib.stamp, lib.frame_seq)
    assert grid.source == "cbf" and grid.mode == "semantic"

    expected = build_grid(objects, CbfSettings())
    np.testing.assert_array_equal(grid.h, expected.h)
    np.testing.assert_array_equal(grid.object_id, expected.object_id)
    np.testing.assert_array_equal(grid.origin, expected.origin)
    f = GridField(grid.origin, grid.resolution, grid.h)
    # inside box 3 and box 7 (h = -bias_i), at the cutoff far away, 0.40 m zero contour
    points = np.array([[0.0, 0.0], [-2.5, 1.0], [4.0, -3.0]])
    np.testing.assert_allclose(f.value(points), [-0.75, -1.5, 1.8], atol=1e-6)
    assert zero_contour_from_face(grid) == pytest.approx(0.40, abs=CELL)

    # a live settings update rebuilds the last library: the geometric CBF, 0.90 m
    grids.drain()

    def geometric() -> CbfGrid | None:
        updates.put(SettingsUpdate(service="cbf", values={"mode": "geometric"}))
        return next((g for g in grids.drain() if g.mode == "geometric"), None)

    g = wait_for(geometric, 15.0, "a geometric grid", interval=0.2)
    np.testing.assert_array_equal(g.h, build_grid(objects, CbfSettings(mode="geometric")).h)
    assert zero_contour_from_face(g) == pytest.approx(0.90, abs=CELL)

    def counters() -> dict[str, int] | None:
        s = status.take()
        ok = s is not None and s.counters.get("settings_applied", 0) >= 1
        return s.counters if s is not None and ok else None

    c = wait_for(counters, 10.0, "a status with the applied settings")
    assert c["grids_published"] >= 2 and c["build_us_last"] > 0
    assert c.get("libraries_rejected", 0) == 0 and c.get("errors", 0) == 0
