"""Segmenters (per-pixel object labels) and the segments built from them.

Two segmenters share one interface, :class:`Segmenter`: ``label(inp) -> Labels``.

* :class:`GroundTruthSegmenter`: the simulator's instance masks and class names (the
  paper's simulation setting). The floor is ``-1`` in the mask.
* :class:`ColorSegmenter`: no masks. A pixel's class is the nearest colour of a table
  in chromaticity (``rgb / (r + g + b)``, unchanged by diffuse shading); instances are
  the 4-connected components of each class's pixels, cut where neighbouring depths
  jump (the paper's real robot "distinguishes between the two drawers based on
  color"). Floor: points below a height, and floor-coloured pixels, are not objects.

:func:`build_segments` turns labels and world points into :class:`SegmentData`
(voxel-averaged world points, centroid, stationarity from the class table).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
from scipy import ndimage

from schemas.classes import SHIPPED, ClassTable, Stationarity
from services.foundation.arrays import BoolArray, Float32Array, FloatArray, Int32Array, UInt8Array
from services.perception.backproject import take, transform, voxel_average
from services.perception.config import (
    ColorClass,
    ColorSegmenterSettings,
    PerceptionSettings,
    class_color_rows,
)
from services.perception.errors import PerceptionError

_LUT_BITS = 6  # bits per channel of the colour segmenter's look-up table
_LUT_IDS = 1 << 20  # instance ids below this are mapped by a look-up table


@dataclass(frozen=True)
class SegmenterInput:
    """What a segmenter may look at, all (H,W) images of one frame.

    rgb: uint8 (H,W,3) or None; depth: float32 (H,W) m, sanitised (0 = no return);
    valid: bool (H,W) pixels with a usable return; points_base: float32 (H,W,3) base
    frame, m (z = height above the floor); instance: int32 (H,W) ground-truth ids or
    None (-1 = none); instances: ground-truth id -> class name.
    """

    rgb: UInt8Array | None
    depth: Float32Array
    valid: BoolArray
    points_base: Float32Array
    instance: Int32Array | None = None
    instances: Mapping[int, str] = field(default_factory=dict)


@dataclass(frozen=True)
class Labels:
    """Per-pixel object labels of one frame.

    label: int32 (H,W), >= 0 an instance id, -1 no object (floor, no return, unknown);
    classes: instance id -> class name (every name is in the class table);
    issues: input problems met, e.g. ``"unknown_class:sofa"``, ``"no_mask"``.
    """

    label: Int32Array
    classes: dict[int, str]
    issues: tuple[str, ...] = ()


class Segmenter(Protocol):
    """Labels the object pixels of a frame."""

    name: str

    def label(self, inp: SegmenterInput) -> Labels:
        """Per-pixel labels; never raises on bad content (it reports issues)."""
        ...


class GroundTruthSegmenter:
    """The simulator's instance masks; instances of classes ``table`` lacks are dropped."""

    name = "ground_truth"

    def __init__(self, table: ClassTable = SHIPPED) -> None:
        self.table = table

    def label(self, inp: SegmenterInput) -> Labels:
        """Label every pixel by the simulator's instance mask (``inp.instance``)."""
        shape = inp.valid.shape
        if inp.instance is None:
            return Labels(np.full(shape, -1, np.int32), {}, ("no_mask",))
        mask = inp.instance
        issues: list[str] = []
        # every id of the mask starts a run of equal pixels (row-major): look at those only
        flat = mask.ravel()
        runs = np.concatenate([flat[:1], flat[np.flatnonzero(flat[1:] != flat[:-1]) + 1]])
        top = int(runs.max()) if runs.size else -1
        if top < 0:
            present = np.zeros(0, np.int64)
        elif top < 1 << 16:
            present = np.flatnonzero(np.bincount(runs + 1, minlength=top + 2)[1:])
        else:
            present = np.unique(runs[runs >= 0])
        classes: dict[int, str] = {}
        for raw in present.tolist():
            i = int(raw)
            name = inp.instances.get(i)
            if name is None:
                issues.append("unlisted_instance")
            elif name not in self.table:
                issues.append(f"unknown_class:{name}")
            else:
                classes[i] = name
        if len(classes) == len(present):
            if runs.size and int(runs.min()) >= -1:  # nothing to clip: the mask is the label
                label = mask.astype(np.int32, copy=False)
            else:
                label = np.where(mask >= 0, mask, -1).astype(np.int32, copy=False)
        else:
            keep = np.isin(mask, np.fromiter(classes, dtype=np.int64, count=len(classes)))
            label = np.where(keep, mask, -1).astype(np.int32, copy=False)
        return Labels(label, classes, tuple(dict.fromkeys(issues)))


def _chroma(rgb: Float32Array) -> Float32Array:
    """Chromaticity rgb / (r + g + b) of (..., 3) colours (black maps to 1/3 each)."""
    s = rgb.sum(axis=-1, keepdims=True)
    out: Float32Array = np.divide(rgb, s, out=np.full_like(rgb, 1.0 / 3.0), where=s > 0)
    return out


class ColorSegmenter:
    """Class from colour, instances from depth connectivity; never reads masks."""

    name = "color"

    def __init__(
        self, settings: ColorSegmenterSettings, table: list[ColorClass] | None = None
    ) -> None:
        """A colour segmenter over the colour -> class rows ``table``.

        ``table``: the colour -> class rows (default: the shipped class table's
        colours, then ``settings.table``; :meth:`PerceptionSettings.color_rows`).
        """
        self.settings = settings
        table = [*class_color_rows(SHIPPED), *settings.table] if table is None else table
        self.class_names: list[str] = list(dict.fromkeys(r.class_name for r in table))
        rows = [np.array(r.color, np.float32) for r in table]
        floor = [np.array(c, np.float32) for c in settings.floor_colors]
        self._ref = _chroma(np.array(rows + floor, np.float32))  # (K + F, 3)
        # reference row -> class index; floor rows -> -1
        self._ref_class = np.array(
            [self.class_names.index(r.class_name) for r in table] + [-1] * len(floor),
            dtype=np.int32,
        )
        n = 1 << _LUT_BITS
        centres = (np.arange(n, dtype=np.float32) + 0.5) * np.float32((256 // n) / 255.0)
        cube = np.stack(np.meshgrid(centres, centres, centres, indexing="ij"), axis=-1)
        self._lut = self._classify_colors(cube.reshape(-1, 3))

    def classify(self, rgb: UInt8Array, candidates: BoolArray) -> Int32Array:
        """Class index (into :attr:`class_names`) of every pixel, -1 = none; int32 (H,W).

        A look-up table over the colour cube quantised to ``_LUT_BITS`` bits per channel
        (classified at each bin's centre, once, at construction) keeps this O(pixels).
        """
        q = (rgb >> np.uint8(8 - _LUT_BITS)).astype(np.int32)
        index = (q[..., 0] << (2 * _LUT_BITS)) | (q[..., 1] << _LUT_BITS) | q[..., 2]
        out: Int32Array = np.where(candidates, self._lut[index], np.int32(-1))
        return out

    def _classify_colors(self, c: Float32Array) -> Int32Array:
        """Class index of colours (N,3) in [0,1], -1 = none (dark, floor or no match)."""
        bright = c.max(axis=1) >= self.settings.min_brightness
        ch = _chroma(c)
        d2 = ((ch[:, None, :] - self._ref[None, :, :]) ** 2).sum(axis=2)
        nearest = d2.argmin(axis=1)
        ok = bright & (d2[np.arange(len(c)), nearest] <= self.settings.max_chroma_distance**2)
        out: Int32Array = np.where(ok, self._ref_class[nearest], -1).astype(np.int32)
        return out

    def depth_edges(self, depth: Float32Array, same: BoolArray) -> BoolArray:
        """Pixels whose depth jumps against a 4-neighbour of the same class; bool (H,W)."""
        s = self.settings
        edge = np.zeros(depth.shape, dtype=bool)
        for axis in (0, 1):
            a = [slice(None), slice(None)]
            b = [slice(None), slice(None)]
            a[axis] = slice(None, -1)
            b[axis] = slice(1, None)
            za, zb = depth[tuple(a)], depth[tuple(b)]
            limit = s.depth_jump + s.depth_jump_relative * np.minimum(za, zb)
            jump = (np.abs(za - zb) > limit) & same[tuple(a)] & same[tuple(b)]
            edge[tuple(a)] |= jump
            edge[tuple(b)] |= jump
        return edge

    def label(self, inp: SegmenterInput) -> Labels:
        """Label every pixel by its nearest reference colour, within the settings' distance."""
        shape = inp.valid.shape
        label = np.full(shape, -1, np.int32)
        if inp.rgb is None:
            return Labels(label, {}, ("no_rgb",))
        s = self.settings
        candidates = inp.valid & (inp.points_base[..., 2] >= s.floor_height)
        cls = self.classify(inp.rgb, candidates)
        classes: dict[int, str] = {}
        next_id = 0
        four = ndimage.generate_binary_structure(2, 1)
        for k, name in enumerate(self.class_names):
            mask = cls == k
            if not mask.any():
                continue
            mask &= ~self.depth_edges(inp.depth, mask)
            comp, n = ndimage.label(mask, structure=four)
            if n == 0:
                continue
            sizes = np.bincount(comp.ravel(), minlength=n + 1)
            big = np.flatnonzero(sizes[1:] >= s.min_component_pixels) + 1
            if len(big) == 0:
                continue
            lut = np.full(n + 1, -1, np.int32)
            lut[big] = np.arange(next_id, next_id + len(big), dtype=np.int32)
            ids = lut[comp]
            label = np.where(ids >= 0, ids, label)
            for i in range(next_id, next_id + len(big)):
                classes[i] = name
            next_id += len(big)
        return Labels(label, classes)


def make_segmenter(settings: PerceptionSettings) -> Segmenter:
    """The segmenter ``settings.segmenter`` names."""
    if settings.segmenter == "ground_truth":
        return GroundTruthSegmenter(settings.class_table)
    if settings.segmenter == "color":
        return ColorSegmenter(settings.color, settings.color_rows())
    raise PerceptionError(f"segmenter: unknown {settings.segmenter!r}")


@dataclass(frozen=True)
class SegmentData:
    """One object instance of a frame.

    instance_id: its id in the frame's label image; class_name: a class of the class
    table; stationarity: 1 likely-static, 0 likely-dynamic; points: float32 (N,3)
    world frame, m, one per occupied voxel (the mean of its pixels); centroid: float64
    (3,) world frame, m, mean of ``points``; n_pixels: pixels it was built from.
    """

    instance_id: int
    class_name: str
    stationarity: Stationarity
    points: Float32Array
    centroid: FloatArray
    n_pixels: int


def build_segments(
    labels: Labels,
    points: Float32Array,
    mask: BoolArray,
    voxel_size: float,
    min_points: int,
    T_world_points: FloatArray | None = None,
    table: ClassTable = SHIPPED,
) -> tuple[list[SegmentData], Int32Array]:
    """The segments of the pixels in ``mask`` (bool (H,W)) with a label.

    Args:
        labels: the segmenter's output.
        points: float32 (H,W,3), m, in the world frame or in the frame that
            ``T_world_points`` places in the world (e.g. the base frame with
            ``T_world_base``); voxels are aligned with the world axes.
        T_world_points: float64 (4,4), the points' frame in the world.
        mask: bool (H,W): pixels that may enter a segment (e.g. depth within the cutoff).
        voxel_size: m.
        min_points: segments with fewer voxels are dropped.
        table: the class table that gives each segment's stationarity.

    Returns:
        The segments (ascending id) and the label image of what they contain
        (int32 (H,W), -1 elsewhere).
    """
    known = np.array(sorted(labels.classes), dtype=np.int64)
    out_label = np.full(mask.shape, -1, np.int32)
    if len(known) == 0:
        return [], out_label
    sel = mask & (labels.label >= 0)
    ids = labels.label[sel]
    # pos: index into known of each selected pixel's label
    top = max(int(ids.max()) if len(ids) else -1, int(known[-1]))
    if top < _LUT_IDS:
        lut = np.full(top + 1, -1, np.int32)
        lut[known] = np.arange(len(known), dtype=np.int32)
        pos = lut[ids]
        ok = pos >= 0
    else:
        ids64 = ids.astype(np.int64)
        pos = np.minimum(np.searchsorted(known, ids64), len(known) - 1).astype(np.int32)
        ok = known[pos] == ids64
    # labels without a class (should not happen) are dropped
    every = bool(ok.all())
    compact = pos if every else pos[ok]
    pts = take(points, sel)
    if not every:
        pts = pts[ok]
    if T_world_points is not None:
        pts = transform(T_world_points, pts)
    centroids, vlab, vcount = voxel_average(pts, compact, voxel_size)
    starts = np.searchsorted(vlab, np.arange(len(known) + 1))
    n_pixels = np.concatenate([[0], np.cumsum(vcount)])[starts]  # pixels before label j
    segments: list[SegmentData] = []
    kept = np.zeros(len(known), dtype=bool)
    for j, instance_id in enumerate(known.tolist()):
        p = centroids[starts[j] : starts[j + 1]]
        if len(p) < min_points:
            continue
        kept[j] = True
        name = labels.classes[int(instance_id)]
        segments.append(
            SegmentData(
                instance_id=int(instance_id),
                class_name=name,
                stationarity=table.stationarity(name),
                points=np.ascontiguousarray(p),
                centroid=p.astype(np.float64).mean(axis=0),
                n_pixels=int(n_pixels[j + 1] - n_pixels[j]),
            )
        )
    if every and kept.all():  # every selected pixel stays
        out_label = np.where(sel, labels.label, np.int32(-1)).astype(np.int32, copy=False)
    elif kept.any():
        out_label[sel] = np.where(ok & kept[pos], ids, np.int32(-1))
    return segments, out_label
