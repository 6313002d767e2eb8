"""What a killed mapper brought back, against the last library it published (pure).

A restarted mapper starts from its last snapshot: :func:`library_restore` reads the run's
record for which library that was, how many published ones it is behind, and what each
object of the last library lost (observations, consistency E[v]).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from services.runner.record import LibraryRow

if TYPE_CHECKING:
    from services.runner.faults import FaultEvent


@dataclass(frozen=True)
class ObjectLoss:
    """What a restart cost one object of the last library before the kill."""

    id: int
    observations_before: int
    observations_restored: int | None
    """None: the restored library lacks the object"""
    consistency_before: float
    consistency_restored: float | None

    @property
    def observations_lost(self) -> int:
        """Observations of the object the restart lost."""
        return self.observations_before - (self.observations_restored or 0)

    @property
    def consistency_change(self) -> float | None:
        """Change of the object's E[v] from before the kill to the restored library."""
        if self.consistency_restored is None:
            return None
        return self.consistency_restored - self.consistency_before


@dataclass(frozen=True)
class LibraryRestore:
    """What a restarted mapper published first, against what it had published before."""

    before: tuple[int, ...]
    """ids of the last library published before the kill"""
    restored: tuple[int, ...] | None
    """ids of the first library after the kill (None: none came)"""
    restored_frame_seq: int | None
    """-1 when it is the restored snapshot"""
    snapshot: tuple[int, ...] | None
    """ids of the library published before the kill with the restored one's stamp (the
    state it came back to), None if there is no such library"""
    stamp_gap: float | None
    """simulation s between the last library before the kill and the restored one"""
    frames_behind: int | None
    """libraries published before the kill newer than the restored one (0: none lost;
    None: no restored library, or it matches none published)"""
    spawned_last: tuple[int, ...]
    """ids the last library before the kill added to the one before it"""
    objects: tuple[ObjectLoss, ...]
    """per object of the last library before the kill"""

    @property
    def lost(self) -> tuple[int, ...]:
        """Ids of the last library before the kill missing from the restored one."""
        return tuple(o.id for o in self.objects if o.observations_restored is None)


def library_restore(ev: FaultEvent, libraries: list[LibraryRow]) -> LibraryRestore | None:
    """For a killed mapper: what came back, against the last library it published."""
    if ev.injected_wall is None:
        return None
    t0 = ev.injected_wall
    before = [lib for lib in libraries if lib.wall_time < t0 and lib.frame_seq >= 0]
    after = [lib for lib in libraries if lib.wall_time >= t0]
    last = before[-1] if before else None
    first = after[0] if after else None
    snap, behind = None, None
    if first is not None:
        k = next((i for i in range(len(before) - 1, -1, -1) if before[i].t == first.t), None)
        if k is not None:
            snap, behind = before[k], len(before) - 1 - k
    losses: list[ObjectLoss] = []
    for oid in () if last is None else last.ids:
        n0, ev0 = last.objects.get(oid, (0, math.nan)) if last is not None else (0, math.nan)
        got = None if first is None else first.objects.get(oid)
        if first is not None and got is None and oid in first.ids:
            got = (0, math.nan)  # a row recorded without per-object figures
        losses.append(
            ObjectLoss(
                oid, n0, None if got is None else got[0], ev0, None if got is None else got[1]
            )
        )
    prev = before[-2].ids if len(before) >= 2 else ()
    return LibraryRestore(
        before=() if last is None else last.ids,
        restored=None if first is None else first.ids,
        restored_frame_seq=None if first is None else first.frame_seq,
        snapshot=None if snap is None else snap.ids,
        stamp_gap=None if first is None or last is None else last.t - first.t,
        frames_behind=behind,
        spawned_last=() if last is None else tuple(i for i in last.ids if i not in prev),
        objects=tuple(losses),
    )


def restore_report(lr: LibraryRestore) -> dict[str, Any]:
    """The ``library`` entry of a mapper kill in run.json."""
    return {
        "before": list(lr.before),
        "restored": None if lr.restored is None else list(lr.restored),
        "restored_frame_seq": lr.restored_frame_seq,
        "snapshot": None if lr.snapshot is None else list(lr.snapshot),
        "stamp_gap": lr.stamp_gap,
        "frames_behind": lr.frames_behind,
        "spawned_last": list(lr.spawned_last),
        "lost": list(lr.lost),
        "objects": [
            {
                "id": o.id,
                "observations_before": o.observations_before,
                "observations_restored": o.observations_restored,
                "observations_lost": o.observations_lost,
                "consistency_before": o.consistency_before,
                "consistency_restored": o.consistency_restored,
                "consistency_change": o.consistency_change,
            }
            for o in lr.objects
        ],
    }
