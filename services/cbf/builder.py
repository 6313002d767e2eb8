"""The CBF grid of successive libraries, rebuilding only what changed.

Bit-identical to :func:`services.cbf.compose.build_grid` of each library on its own
(tested on random sequences of changes).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from services.cbf.compose import (
    CbfGridResult,
    GroupField,
    Members,
    apply_group,
    compose_box,
    grid_params,
    group_field,
    object_groups,
)
from services.cbf.config import CbfSettings
from services.cbf.errors import CbfError
from services.cbf.objects import CbfObject, check_extent, validate_object
from services.cbf.surface import Stencil, SurfaceWindow, sample_stencil, sample_surface
from services.foundation.arrays import FloatArray, Int32Array


def _same_array(a: npt.NDArray[np.generic], b: npt.NDArray[np.generic]) -> bool:
    return a is b or (a.shape == b.shape and a.dtype == b.dtype and bool(np.array_equal(a, b)))


def _same_window(a: SurfaceWindow | None, b: SurfaceWindow | None) -> bool:
    if a is None or b is None:
        return a is b
    return a.ix0 == b.ix0 and a.iy0 == b.iy0 and _same_array(a.mask, b.mask)


@dataclass(eq=False)
class _Seen:
    """What the builder remembers of one object: its inputs and its zero-level set."""

    obj: CbfObject
    window: SurfaceWindow | None
    stencil: Stencil | None

    def same_placement(self, obj: CbfObject) -> bool:
        """Same voxel size, origin and TSDF shape: same sample stencil."""
        o = self.obj
        return (
            o.voxel_size == obj.voxel_size
            and o.distance.shape == obj.distance.shape
            and _same_array(np.asarray(o.origin), np.asarray(obj.origin))
        )

    def same_geometry(self, obj: CbfObject) -> bool:
        """Same TSDF (values and weights), voxel size and origin: same window."""
        o = self.obj
        return (
            o.voxel_size == obj.voxel_size
            and _same_array(np.asarray(o.origin), np.asarray(obj.origin))
            and _same_array(o.distance, obj.distance)
            and _same_array(o.weight, obj.weight)
        )

    def same(self, obj: CbfObject) -> bool:
        """Same everything the grid depends on (so it passed validation before)."""
        o = self.obj
        return (
            o.stationarity == obj.stationarity
            and o.consistency == obj.consistency
            and self.same_geometry(obj)
        )


class GridBuilder:
    """:func:`~services.cbf.compose.build_grid` that remembers the last library.

    An object whose TSDF, pose (origin), class (stationarity) and E[v] are unchanged
    keeps its zero-level set, and one whose TSDF changed but whose zero-level set came out
    the same keeps it too; a group whose members' zero-level sets are unchanged keeps its
    distance transform, and only the cells within the windows of groups that changed are
    composed again (the final minimum is per cell, so elsewhere it cannot change). The result is
    bit-identical to ``build_grid`` (tested on random sequences of changes); a change of
    settings or of the grid's extent starts from scratch.

    Counters of the last build: ``rebuilt`` / ``reused`` objects (sampled again or not)
    and ``transforms`` (distance transforms run).
    """

    def __init__(self) -> None:
        self._seen: dict[int, _Seen] = {}
        self._fields: list[tuple[tuple[float, float], Members, GroupField]] = []
        self._key: tuple[object, ...] | None = None
        self._h: FloatArray | None = None
        self._ids: Int32Array | None = None
        self.rebuilt = self.reused = self.transforms = 0

    def build(self, objects: Sequence[CbfObject], settings: CbfSettings) -> CbfGridResult:
        """The grid of ``objects``; raises :class:`CbfError` like ``build_grid``."""
        same_settings = self._key is not None and self._key[0] == settings
        seen_ids: dict[int, int] = {}
        for k, obj in enumerate(objects):
            if obj.id in seen_ids:
                raise CbfError(
                    f"objects[{k}] (id {obj.id}): id duplicates objects[{seen_ids[obj.id]}].id"
                )
            seen_ids[obj.id] = k
            prev = self._seen.get(obj.id)
            if prev is None or not same_settings or not prev.same(obj):
                validate_object(k, obj, settings)
        origin, nx, ny = check_extent(objects, settings)
        key = (settings, float(origin[0]), float(origin[1]), nx, ny)
        if not same_settings or key[1:] != (self._key or ())[1:]:
            self._seen.clear()
            self._fields = []
            self._h = self._ids = None
        self.rebuilt = self.reused = self.transforms = 0

        windows: list[SurfaceWindow | None] = []
        seen: dict[int, _Seen] = {}
        for obj in objects:
            prev = self._seen.get(obj.id)
            if prev is not None and prev.same_geometry(obj):
                win, stencil = prev.window, prev.stencil
                self.reused += 1
            else:
                if prev is not None and prev.same_placement(obj):
                    stencil = prev.stencil
                else:
                    stencil = sample_stencil(obj, settings, origin, nx, ny)
                win = (
                    None
                    if stencil is None
                    else sample_surface(obj, settings, origin, nx, ny, stencil)
                )
                self.rebuilt += 1
                if prev is not None and _same_window(prev.window, win):
                    win = prev.window  # a new TSDF with the same zero-level set
            windows.append(win)
            seen[obj.id] = _Seen(obj, win, stencil)
        self._seen = seen

        fields: list[tuple[tuple[float, float], Members, GroupField]] = []
        old = list(self._fields)
        for sb, members in object_groups(objects, windows, settings).items():
            field = None
            for i, (osb, omembers, ofield) in enumerate(old):
                if (
                    osb == sb
                    and len(omembers) == len(members)
                    and all(
                        a[0] == b[0] and a[1] is b[1]
                        for a, b in zip(omembers, members, strict=True)
                    )
                ):
                    field = ofield
                    del old[i]
                    break
            if field is None:
                field = group_field(sb[0], sb[1], members, settings, nx, ny)
                self.transforms += 1
            fields.append((sb, members, field))
        self._compose(fields, settings, nx, ny)
        self._fields = fields
        self._key = key
        assert self._h is not None and self._ids is not None
        return CbfGridResult(
            origin=origin,
            resolution=settings.resolution,
            h=self._h.astype(np.float32),
            object_id=self._ids.copy(),
            mode=settings.mode,
            params=grid_params(settings),
        )

    def _compose(
        self,
        fields: list[tuple[tuple[float, float], Members, GroupField]],
        settings: CbfSettings,
        nx: int,
        ny: int,
    ) -> None:
        new = [f for _, _, f in fields]
        before = [f for _, _, f in self._fields]
        kept_now = [f for f in new if any(f is b for b in before)]
        kept_before = [b for b in before if any(b is f for f in new)]
        if self._h is None or self._ids is None or kept_now != kept_before:
            # first grid, or the kept groups changed order (a tie could go the other way)
            self._h = np.full((ny, nx), settings.cutoff, dtype=np.float64)
            self._ids = np.full((ny, nx), -1, dtype=np.int32)
            for f in new:
                apply_group(self._h, self._ids, f)
            return
        dirty = [f for f in new if not any(f is b for b in before)]
        dirty += [b for b in before if not any(b is f for f in new)]
        boxes: list[tuple[int, int, int, int]] = []
        for d in dirty:  # overlapping windows are composed once, as their bounding box
            box = (d.wy0, d.wy1, d.wx0, d.wx1)
            for i, b in enumerate(boxes):
                if box[0] < b[1] and b[0] < box[1] and box[2] < b[3] and b[2] < box[3]:
                    boxes[i] = (
                        min(b[0], box[0]),
                        max(b[1], box[1]),
                        min(b[2], box[2]),
                        max(b[3], box[3]),
                    )
                    break
            else:
                boxes.append(box)
        for box in boxes:  # compose every cell of the box again, all groups in order
            compose_box(self._h, self._ids, new, box, settings.cutoff)
