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
    GroupDistance,
    GroupField,
    Members,
    Window,
    apply_group,
    group_distance,
    group_window,
    object_groups,
    term_field,
)
from services.cbf.config import CbfSettings
from services.cbf.errors import CbfError
from services.cbf.objects import CbfObject, check_extent, validate_object
from services.cbf.surface import Stencil, SurfaceWindow, sample_stencil, sample_surface
from services.foundation.arrays import FloatArray, Int32Array


def _same_array(a: npt.NDArray[np.generic], b: npt.NDArray[np.generic]) -> bool:
    return a is b or (a.shape == b.shape and a.dtype == b.dtype and bool(np.array_equal(a, b)))


def _union(a: Window, b: Window) -> Window:
    return min(a[0], b[0]), max(a[1], b[1]), min(a[2], b[2]), max(a[3], b[3])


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
        self._fields: list[_Group] = []
        self._key: tuple[object, ...] | None = None
        self._h: FloatArray | None = None
        self._ids: Int32Array | None = None
        self._win: Int32Array | None = None
        self.rebuilt = self.reused = self.transforms = 0

    def build(self, objects: Sequence[CbfObject], settings: CbfSettings) -> CbfGridResult:
        """The grid of ``objects``; raises :class:`CbfError` like ``build_grid``."""
        same_settings = self._key is not None and (
            self._key[0] is settings or self._key[0] == settings
        )
        seen_ids: dict[int, int] = {}
        for k, obj in enumerate(objects):
            if obj.id in seen_ids:
                raise CbfError(
                    f"objects[{k}] (id {obj.id}): id duplicates objects[{seen_ids[obj.id]}].id"
                )
            seen_ids[obj.id] = k
            prev = self._seen.get(obj.id)
            if prev is None or not same_settings:
                validate_object(k, obj, settings)
            elif not prev.same(obj):
                validate_object(k, obj, settings, known=prev.obj)
        origin, nx, ny = check_extent(objects, settings)
        key = (settings, float(origin[0]), float(origin[1]), nx, ny)
        if not same_settings or key[1:] != (self._key or ())[1:]:
            self._seen.clear()
            self._fields = []
            self._h = self._ids = self._win = None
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

        fields: list[_Group] = []
        # keyed by the windows' id(): the old groups keep their windows alive, so a key
        # that matches names the very same windows
        old = {(g.sb, _members_key(g.members)): g for g in self._fields}
        kept = {_members_key(g.members): g.dist for g in self._fields}
        for sb, members in object_groups(objects, windows, settings).items():
            mkey = _members_key(members)
            group = old.pop((sb, mkey), None)
            if group is None:
                window = group_window(sb[0], sb[1], members, settings, nx, ny)
                # the distances of the same zero-level sets serve any (slope, bias)
                dist = kept.get(mkey)
                if dist is None or not dist.contains(window):
                    grown = window if dist is None else _union(window, dist.window)
                    dist = group_distance(members, grown, settings.resolution)
                    self.transforms += 1
                group = _Group(sb, members, dist, term_field(dist, window, sb[0], sb[1]))
            fields.append(group)
        self._compose(fields, settings, nx, ny)
        self._fields = fields
        self._key = key
        assert self._h is not None and self._ids is not None
        return CbfGridResult.of(origin, self._h, self._ids.copy(), settings)

    def _compose(self, groups: list[_Group], settings: CbfSettings, nx: int, ny: int) -> None:
        """The per-cell minimum of the groups' terms, again only where it can have changed.

        Besides h and object_id the builder keeps ``win``, the position (in ``groups``) of
        the group attaining the minimum per cell (-1: the cutoff). A group that is gone
        leaves the cells it attained to be composed again from all groups; a new group
        then takes the cells where it is below the minimum, or equal to it and earlier
        in the order than the group attaining it, which is what composing every group
        in order with a strict ``<`` gives. A group replaced at the same place by one with
        the same object ids per cell (the same zero-level sets with another E[v], or the
        same one object with another zero-level set) keeps the cells where its term did
        not rise; only the cells it attained and where it rose are composed again.
        """
        new = [g.field for g in groups]
        before = [g.field for g in self._fields]
        new_ids, before_ids = {id(f) for f in new}, {id(b) for b in before}
        kept_now = [f for f in new if id(f) in before_ids]
        kept_before = [b for b in before if id(b) in new_ids]
        h, ids, win = self._h, self._ids, self._win
        if h is None or ids is None or win is None or kept_now != kept_before:
            # first grid, or the kept groups changed order (a tie could go the other way)
            h = self._h = np.full((ny, nx), settings.cutoff, dtype=np.float64)
            ids = self._ids = np.full((ny, nx), -1, dtype=np.int32)
            win = self._win = np.full((ny, nx), -1, dtype=np.int32)
            for q, f in enumerate(new):
                apply_group(h, ids, f, rank=(win, q))
            return
        if len(kept_now) == len(new) == len(before):
            return  # the same groups in the same order
        position = {id(f): q for q, f in enumerate(new)}
        kept_ahead_old = np.cumsum([0] + [id(b) in new_ids for b in before]).tolist()
        kept_ahead_new = np.cumsum([0] + [id(f) in before_ids for f in new]).tolist()
        lut = np.arange(-1, len(before), dtype=np.int32)  # old win + 1 -> new win
        boxes: list[Window] = []
        for q_old, g_old in enumerate(self._fields):
            f_old = g_old.field
            q_new = position.get(id(f_old))
            if q_new is not None:
                lut[q_old + 1] = q_new
                continue
            # gone: its cells are composed again, unless its successor at the same
            # place is not above it there
            succ = groups[q_old] if q_old < len(groups) else None
            # a successor with the same object ids per cell (the same distances, or the
            # same one object) keeps every cell where its term is not above the old one
            same = (
                succ is not None
                and id(succ.field) not in before_ids
                # and as many kept groups before it as before the old one, so that ties
                # with them still go the same way
                and kept_ahead_old[q_old] == kept_ahead_new[q_old]
                and (
                    succ.dist is g_old.dist
                    or (
                        isinstance(succ.field.ids, int)
                        and isinstance(f_old.ids, int)
                        and succ.field.ids == f_old.ids
                    )
                )
            )
            lut[q_old + 1] = q_old if same else -2
            box = (f_old.wy0, f_old.wy1, f_old.wx0, f_old.wx1)
            lost = win[box[0] : box[1], box[2] : box[3]] == q_old
            if same and succ is not None:
                lost &= ~_not_above(succ.field, f_old)
            rows = np.flatnonzero(lost.any(axis=1))
            if rows.size:
                cols = np.flatnonzero(lost.any(axis=0))
                boxes.append(
                    (
                        box[0] + int(rows[0]),
                        box[0] + int(rows[-1]) + 1,
                        box[2] + int(cols[0]),
                        box[2] + int(cols[-1]) + 1,
                    )
                )
        if lut.tolist() != list(range(-1, len(before))):
            win[...] = lut[win + 1]
        one_id = np.array([-1] + [f.ids if isinstance(f.ids, int) else -1 for f in new], np.int32)
        for box in _merge(boxes):
            y0, y1, x0, x1 = box
            h[y0:y1, x0:x1] = settings.cutoff
            win[y0:y1, x0:x1] = -1
            for q, f in enumerate(new):
                apply_group(h, None, f, box, rank=(win, q))
            # object ids from the winners: one-object groups by table, others per cell
            np.take(one_id, win[y0:y1, x0:x1] + 1, out=ids[y0:y1, x0:x1])
            for q, f in enumerate(new):
                if isinstance(f.ids, np.ndarray):
                    _ids_where_won(ids, win, f, q, box)
        for q, f in enumerate(new):
            if id(f) not in before_ids:
                apply_group(h, ids, f, rank=(win, q), ties=True)


@dataclass(eq=False)
class _Group:
    """One (slope, bias) group of the last library: members, distances and term."""

    sb: tuple[float, float]
    members: Members
    dist: GroupDistance
    field: GroupField


def _members_key(members: Members) -> tuple[tuple[int, int], ...]:
    return tuple((oid, id(w)) for oid, w in members)


def _merge(boxes: list[Window]) -> list[Window]:
    """Overlapping boxes merged into their bounding boxes."""
    out: list[Window] = []
    for box in boxes:
        for i, b in enumerate(out):
            if box[0] < b[1] and b[0] < box[1] and box[2] < b[3] and b[2] < box[3]:
                out[i] = _union(b, box)
                break
        else:
            out.append(box)
    return out


def _not_above(f: GroupField, g: GroupField) -> npt.NDArray[np.bool_]:
    """On g's window: True where f's term is <= g's (False outside f's window)."""
    out = np.zeros((g.wy1 - g.wy0, g.wx1 - g.wx0), dtype=bool)
    y0, y1 = max(f.wy0, g.wy0), min(f.wy1, g.wy1)
    x0, x1 = max(f.wx0, g.wx0), min(f.wx1, g.wx1)
    if y0 < y1 and x0 < x1:
        np.less_equal(
            f.h[y0 - f.wy0 : y1 - f.wy0, x0 - f.wx0 : x1 - f.wx0],
            g.h[y0 - g.wy0 : y1 - g.wy0, x0 - g.wx0 : x1 - g.wx0],
            out=out[y0 - g.wy0 : y1 - g.wy0, x0 - g.wx0 : x1 - g.wx0],
        )
    return out


def _ids_where_won(ids: Int32Array, win: Int32Array, f: GroupField, q: int, box: Window) -> None:
    """The object ids of a many-object group at the cells of ``box`` it attains."""
    y0, y1 = max(f.wy0, box[0]), min(f.wy1, box[1])
    x0, x1 = max(f.wx0, box[2]), min(f.wx1, box[3])
    if y0 < y1 and x0 < x1 and isinstance(f.ids, np.ndarray):
        np.copyto(
            ids[y0:y1, x0:x1],
            f.ids[y0 - f.wy0 : y1 - f.wy0, x0 - f.wx0 : x1 - f.wx0],
            where=win[y0:y1, x0:x1] == q,
        )
