"""Reset/1 over a real zenoh router into a real service process (the cbf)."""

from __future__ import annotations

import numpy as np

from schemas.messages import CbfGrid, Reset, ServiceStatus
from services.bus import Bus
from services.cbf.compose import build_grid
from services.cbf.config import CbfSettings
from tests.cbf.cbf_fixtures import CbfOnTheBus
from tests.cbf.test_cbf_node import library_message, two_boxes
from tests.conftest import Procs
from tests.util import wait_for


def test_a_reset_service_answers_as_a_fresh_one_with_the_reset_settings(
    router: str, test_bus: Bus, procs: Procs
) -> None:
    cbf = CbfOnTheBus(test_bus)
    grids, status, libraries, resets = cbf.grids, cbf.status, cbf.libraries, cbf.resets
    proc = cbf.start(procs, router, "cutoff=1.5")
    objects = two_boxes()
    frames = iter(range(10_000))

    def grid_of(mode: str) -> CbfGrid:
        def one() -> CbfGrid | None:
            n = next(frames)
            libraries.put(library_message(objects, stamp=0.2 * n, frame_seq=n))
            return next((g for g in grids.drain() if g.mode == mode), None)

        return wait_for(one, 15.0, f"a {mode} grid", interval=0.2)

    first = grid_of("semantic")
    assert first.params.cutoff == 1.5

    resets.put(Reset(run_id="episode-1", settings={"cbf": {"mode": "geometric"}}))

    def reset_up() -> ServiceStatus | None:
        s = status.take()
        return s if s is not None and s.run_id == "episode-1" else None

    up = wait_for(reset_up, 15.0, "the status of the reset cbf")
    assert up.counters.get("grids_published", 0) == 0 and up.counters["resets"] == 1
    grids.drain()
    g = grid_of("geometric")
    fresh = build_grid(objects, CbfSettings(mode="geometric", cutoff=1.5))
    np.testing.assert_array_equal(g.h, fresh.h)  # start settings kept, reset ones on top
    assert g.seq == 0  # a fresh node's publisher
    assert proc.poll() is None  # the same process, never restarted

    resets.put(Reset(run_id="episode-2"))  # no settings: back to the start settings
    wait_for(
        lambda: (s := status.take()) is not None and s.run_id == "episode-2",
        15.0,
        "the second reset",
    )
    grids.drain()
    back = grid_of("semantic")
    np.testing.assert_array_equal(back.h, first.h)
