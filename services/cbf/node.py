"""The cbf service's bus shell: ObjectLibrary/2 in, CbfGrid/2 out, live settings.

Inputs: ``mapper/objects`` (every ObjectLibrary/2 rebuilt into the full library at the
bus edge, :meth:`services.bus.Bus.latest_library`, which asks the mapper for a key
library when it cannot; then latest wins: only the newest library matters) and
``settings/cbf`` (a FIFO: every update is applied or rejected on its own). Output:
``cbf/grid``, one grid per library, so the lockstep loop can wait for the grid of
frame n. Every grid's header carries the ``stamp`` and ``frame_seq`` of the newest
library received; its body says which library its content was built from
(``library_seq``, ``library_stamp``, ``library_frame_seq``, ``library_source``) and, in
``degraded``, why that is not the newest library (None when it is). ``library_stamp`` is
the time of that library's map data: its ``map_stamp`` (the newest observation the mapper
integrated), else its header stamp.

Rejected library (the core raises :class:`CbfError`: inconsistent TSDF shapes, duplicate
ids, absurd sizes, ...): counted in ``libraries_rejected``, the reason logged once and
kept in ``last_error``, the state becomes ``degraded``, and the last good grid is
re-published with the rejected library's ``stamp``/``frame_seq`` (so the lockstep loop
keeps flowing) but its own, older ``library_*`` fields and ``degraded`` set to the
reason, so no reader can take it for a map of the newest data (the controller stops
on it with ``stale_map``). Before the first good grid nothing is published. The next
good library returns the state to ``running`` and ``degraded`` to None.

Live settings (`services.runtime.LiveSettings`: SettingsUpdate with ``service ==
"cbf"``; dotted keys as ``--set``): all or nothing. The update is applied to the current
settings and re-validated strictly by :class:`CbfSettings` (so ``True`` is not a number
and ``"0.5"`` not a float); if there is a good library it is also rebuilt with the new
settings, and an update that library cannot be built with (e.g. a resolution that makes
the grid exceed ``max_cells``) is rejected too. An applied update publishes the rebuilt
grid at once. Counted: ``settings_applied``, ``settings_rejected`` (the reason in
``last_error``, logged once).

Other counters: ``grids_published`` (every grid sent, re-publications included),
``grids_republished`` (the last good grid sent again for a rejected library),
``grids_built``, ``build_us_last`` and ``build_us_avg`` (time of one
library-to-grid build in microseconds: the last one, and an exponential moving
average over about the last ten builds).

No computation runs in callbacks: the loop waits on ``bus.wait``, then looks at its
mailboxes. An unexpected exception is counted (``errors``), remembered in
``last_error`` and the loop goes on; for a library it is handled as a rejection
(the last good grid goes out again).
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass

import numpy as np

from schemas.keys import CBF_GRID
from schemas.messages import CbfGrid, CbfParams, ObjectLibrary, SettingsUpdate
from services.bus import Bus, Latest
from services.cbf.builder import GridBuilder
from services.cbf.compose import CbfGridResult
from services.cbf.config import CbfSettings
from services.cbf.errors import CbfError
from services.cbf.objects import CbfObject
from services.runtime import ReactiveNode, SettingsError, start_node

BUILD_AVG_WEIGHT = 0.2
"""Weight of the newest build in ``build_us_avg`` (about ten builds of memory)."""


def library_objects(library: ObjectLibrary) -> list[CbfObject]:
    """The core's view of a decoded library (arrays are shared, not copied)."""
    return [
        CbfObject(
            id=o.id,
            stationarity=o.stationarity,
            consistency=o.consistency,
            origin=np.asarray(o.tsdf.origin, dtype=np.float64),
            voxel_size=o.tsdf.voxel_size,
            distance=o.tsdf.distance,
            weight=o.tsdf.weight,
        )
        for o in library.objects
    ]


def grid_message(result: CbfGridResult, lib: LibraryInput) -> CbfGrid:
    """The wire CbfGrid of ``lib``'s built grid, header stamped with ``lib``.

    Its seq, wall_time and source are left to the publisher.
    """
    return CbfGrid(
        stamp=lib.stamp,
        frame_seq=lib.frame_seq,
        origin=[float(result.origin[0]), float(result.origin[1])],
        resolution=float(result.resolution),
        h=result.h,
        object_id=result.object_id,
        mode=result.mode,
        params=CbfParams(**{k: float(v) for k, v in result.params.items()}),
        library_seq=lib.seq,
        library_stamp=lib.map_stamp,
        library_frame_seq=lib.frame_seq,
        library_source=lib.source,
        degraded=None,
    )


@dataclass(frozen=True, eq=False)
class LibraryInput:
    """A received library as the node keeps it."""

    seq: int
    """seq of the ObjectLibrary message (becomes the grid's library_seq)."""
    stamp: float
    """Simulation time of the library (its header), s."""
    map_stamp: float
    """Simulation time of its map data (``map_stamp``, else the header's stamp), s."""
    frame_seq: int
    """Sensor frame the library derives from."""
    source: str
    """Publishing service of the library."""
    objects: list[CbfObject]
    """Its objects in the core's form."""

    @classmethod
    def of(cls, library: ObjectLibrary) -> LibraryInput:
        """What the node keeps of a decoded library (arrays shared, not copied)."""
        map_stamp = library.stamp if library.map_stamp is None else library.map_stamp
        return cls(
            library.seq,
            library.stamp,
            map_stamp,
            library.frame_seq,
            library.source,
            library_objects(library),
        )


class CbfNode(ReactiveNode[CbfSettings]):
    """Owns the subscriptions, the settings, the last good grid; ``run`` is the loop."""

    def __init__(self, bus: Bus, settings: CbfSettings) -> None:
        super().__init__(bus, settings)
        self.libraries: Latest[ObjectLibrary] = bus.latest_library()
        self.pub = bus.publisher(CBF_GRID)
        self.good: LibraryInput | None = None
        """The last library that built into a grid."""
        self.grid: CbfGrid | None = None
        """The grid of ``good`` under the current settings (header as last published)."""
        self.latest: tuple[float, int] | None = None
        """(stamp, frame_seq) of the newest library received, good or not."""
        self.rejected: str | None = None
        """Why the newest library built no grid (None if it did): the grids' ``degraded``."""
        self._build_avg_us: float | None = None
        self.builder = GridBuilder()
        """Rebuilds only the objects that changed since the last library (same grid)."""

    # -- building -----------------------------------------------------------------------
    def build(self, lib: LibraryInput, settings: CbfSettings) -> CbfGrid:
        """Build ``lib`` under ``settings`` and time it; raises CbfError if rejected."""
        t0 = time.perf_counter_ns()
        result = self.builder.build(lib.objects, settings)
        us = (time.perf_counter_ns() - t0) // 1000
        self._build_avg_us = (
            float(us)
            if self._build_avg_us is None
            else self._build_avg_us + BUILD_AVG_WEIGHT * (us - self._build_avg_us)
        )
        self.bus.status.set("build_us_last", int(us))
        self.bus.status.set("build_us_avg", round(self._build_avg_us))
        self.bus.status.count("grids_built")
        self.bus.status.set("objects_rebuilt_last", self.builder.rebuilt)
        return grid_message(result, lib)

    def publish(self, grid: CbfGrid) -> None:
        """Send ``grid`` stamped with the newest library's stamp and frame_seq.

        Its ``degraded`` says why it is not built from that library (None if it is).
        """
        update: dict[str, object] = {"degraded": self.rejected}
        if self.latest is not None:
            update |= {"stamp": self.latest[0], "frame_seq": self.latest[1]}
        grid = grid.model_copy(update=update)
        self.pub.put(grid)
        self.bus.status.count("grids_published")
        self.bus.status.tick()

    # -- inputs -------------------------------------------------------------------------
    def handle_library(self, library: ObjectLibrary) -> None:
        """Build and publish one library; on rejection re-publish the last good grid."""
        self.latest = (library.stamp, library.frame_seq)
        try:
            lib = LibraryInput.of(library)
            grid = self.build(lib, self.settings)
        except CbfError as exc:
            self.bus.status.refuse("libraries", f"library seq {library.seq}: {exc}")
            self._fall_back(f"library seq {library.seq} rejected: {exc}")
            return
        except Exception as exc:  # a core bug must not stall the lockstep loop
            self.bus.status.error("build", exc)
            self._fall_back(f"library seq {library.seq}: build failed: {type(exc).__name__}: {exc}")
            return
        self.good, self.grid, self.rejected = lib, grid, None
        self.bus.status.state = "running"
        self.publish(grid)

    def _fall_back(self, reason: str) -> None:
        self.rejected = reason[:500]
        self.bus.status.state = "degraded"
        if self.grid is not None:
            self.bus.status.count("grids_republished")
            self.publish(self.grid)

    def describe(self) -> str:
        """The start-up line of the log."""
        s = self.settings
        return f"mode {s.mode}, resolution {s.resolution:.3f} m, cutoff {s.cutoff:.2f}"

    def apply_settings(self, update: SettingsUpdate) -> bool:
        """Apply one update all or nothing; True if applied (``self.grid`` then rebuilt).

        The update is refused too if the last good library cannot be built with it.
        """
        rebuilt: list[CbfGrid] = []

        def check(new: CbfSettings) -> None:
            if self.good is None:
                return
            try:
                rebuilt.append(self.build(self.good, new))
            except CbfError as exc:
                raise SettingsError(
                    f"the current library cannot be built with them: {exc}"
                ) from None

        if self.live.apply(update, check) is None:
            return False
        if rebuilt:
            self.grid = rebuilt[0]
        return True

    # -- loop ---------------------------------------------------------------------------
    def step(self) -> None:
        """Handle everything that arrived: settings first, then the newest library."""
        rebuilt = False
        for update in self.live.updates.drain():
            rebuilt |= self.apply_settings(update) and self.good is not None
        library = self.libraries.take()
        if library is not None:
            self.handle_library(library)
        elif rebuilt and self.grid is not None:
            self.publish(self.grid)


def run(bus: Bus, settings: CbfSettings, stop: threading.Event) -> None:
    """Service entry point (`services.runtime.service_main`)."""
    start_node(bus, CbfNode(bus, settings), stop)
