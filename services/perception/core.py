"""The perception pipeline of one frame: segment, localise, build observations.

Localisation model: the published pose is ``pose_k = C_k ∘ odom_k``, where the
correction ``C`` (SE(2)) absorbs the odometry drift. Each frame predicts with the last
correction, ``C_{k-1} ∘ odom_k``, registers the frame's likely-static points on the
static map (:mod:`services.perception.localise`) and, when the registration is
accepted, sets ``C_k = pose_k ∘ odom_k^-1``; otherwise the prediction is published
with ``localisation = "odometry"`` and the reason. The frame's likely-static points
then enter the static map at the published pose. Likely-dynamic points are never used
unless ``use_all_points`` (an ablation) is set.

Bad input never raises here (except non-finite odometry, which leaves no pose to
publish): a frame without a camera or with wrongly shaped depth gives the odometry pose
and no observation; NaN or negative depth counts as no return; unknown classes are
dropped. Every such problem is listed in ``PerceptionResult.issues``.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from services.foundation.arrays import BoolArray, Float32Array, FloatArray, Int32Array, UInt8Array
from services.foundation.camera import PinholeCamera
from services.foundation.se2 import Pose2
from services.perception.backproject import pixel_rays, ray_points, transform
from services.perception.config import PerceptionSettings
from services.perception.decimate import block_footprints
from services.perception.errors import FrameError
from services.perception.localise import IcpResult, localise
from services.perception.segment import (
    Labels,
    SegmentData,
    SegmenterInput,
    build_segments,
    make_segmenter,
)
from services.perception.static_map import StaticMap, cell_average

Localisation = Literal["registered", "odometry"]


@dataclass(frozen=True)
class FrameInput:
    """One RGB-D frame as the core sees it (images (H,W) as the camera says).

    stamp: simulation time, s; odometry: noisy dead-reckoning ``T_world_base``;
    camera: intrinsics and mount, or None if the frame has none; depth: float32 (H,W)
    m along the optical axis, 0 = no return (NaN tolerated, counted); rgb: uint8
    (H,W,3); instance: int32 (H,W) ground-truth ids, -1 = none; instances: id -> class.
    """

    stamp: float
    odometry: Pose2
    camera: PinholeCamera | None
    depth: Float32Array | None
    rgb: UInt8Array | None = None
    instance: Int32Array | None = None
    instances: Mapping[int, str] = field(default_factory=dict)


@dataclass(frozen=True)
class ObservationData:
    """What Observations/1 carries besides the pose.

    T_world_camera: float64 (4,4) at the published pose; depth: float32 (H,W) m, 0 where
    there is no return or the pixel is beyond the cutoff; instance: int32 (H,W), the
    published segments' ids, -1 elsewhere; segments: ascending instance id.
    """

    T_world_camera: FloatArray
    depth: Float32Array
    instance: Int32Array
    segments: list[SegmentData]


@dataclass(frozen=True)
class PerceptionResult:
    """The outcome of one frame.

    pose: published ``T_world_base``; localisation: ``"registered"`` or ``"odometry"``;
    reason: why (an ``IcpResult.reason``, or ``"localisation_off"``, ``"no_camera"``,
    ``"bad_depth"``); issues: input problems (``"nan_depth"``, ``"no_valid_depth"``,
    ``"unknown_class:<name>"``...); observation: None when the frame had no usable
    camera or depth; icp: the registration, if one ran; n_static: source points used.
    """

    pose: Pose2
    localisation: Localisation
    reason: str
    issues: tuple[str, ...]
    observation: ObservationData | None
    icp: IcpResult | None = None
    n_static: int = 0


def _shape_ok(a: np.ndarray | None, shape: tuple[int, ...]) -> bool:
    return a is not None and a.shape == shape


class Perception:
    """Stateful perception core: static map and odometry correction across frames."""

    def __init__(self, settings: PerceptionSettings) -> None:
        self.settings = settings
        self.segmenter = make_segmenter(settings)
        self.static_map = StaticMap(settings.static_map)
        self.correction = Pose2.identity()
        """``C``: published pose = C ∘ odometry."""
        self.frames = 0
        """frames processed since the last reset"""
        self._last_stamp: float | None = None
        self._rays: tuple[tuple[object, bytes], Float32Array] | None = None

    def reset(self) -> None:
        """Forget the map and the correction (e.g. the simulation restarted)."""
        self.static_map.clear()
        self.correction = Pose2.identity()
        self.frames = 0
        self._last_stamp = None

    def configure(self, settings: PerceptionSettings) -> None:
        """Apply new settings; the map is kept unless its own settings changed."""
        if settings.static_map != self.settings.static_map:
            self.static_map = StaticMap(settings.static_map)
        self.settings = settings
        self.segmenter = make_segmenter(settings)

    def _base_rays(self, camera: PinholeCamera) -> Float32Array:
        """Each pixel's ray in the base frame, float32 (3,H,W) (cached).

        float32 (3,H,W): each pixel's ray ``R_base_camera (u', v', 1)``, one plane per
        coordinate (cached).
        """
        key = (camera.key(), camera.T_base_camera.tobytes())
        if self._rays is None or self._rays[0] != key:
            ru, rv = pixel_rays(camera)
            rays = np.stack([ru, rv, np.ones_like(ru)], axis=-1)
            rays = transform(camera.T_base_camera, rays) - camera.T_base_camera[:3, 3].astype(
                np.float32
            )
            self._rays = (key, np.ascontiguousarray(np.moveaxis(rays, -1, 0)))
        return self._rays[1]

    def process(self, frame: FrameInput) -> PerceptionResult:
        """Segment and localise one frame.

        Raises:
            FrameError: the odometry is not finite (there is no pose to fall back on).
        """
        odom = frame.odometry
        if not odom.is_finite():
            raise FrameError(f"odometry: must be finite, got {odom}")
        issues: list[str] = []
        if self._last_stamp is not None and frame.stamp < self._last_stamp:
            self.reset()
            issues.append("time_reversed")
        self._last_stamp = frame.stamp
        self.frames += 1
        prediction = self.correction @ odom if self.settings.localise else odom
        s = self.settings

        camera = frame.camera
        if camera is None:
            return PerceptionResult(
                prediction, "odometry", "no_camera", (*issues, "no_camera"), None
            )
        if not _shape_ok(frame.depth, camera.shape) or frame.depth is None:
            return PerceptionResult(
                prediction, "odometry", "bad_depth", (*issues, "bad_shape:depth"), None
            )
        rgb = frame.rgb if _shape_ok(frame.rgb, (*camera.shape, 3)) else None
        if frame.rgb is not None and rgb is None:
            issues.append("bad_shape:rgb")
        instance = frame.instance if _shape_ok(frame.instance, camera.shape) else None
        if frame.instance is not None and instance is None:
            issues.append("bad_shape:instance")

        depth_in = frame.depth.astype(np.float32, copy=False)
        returns = depth_in > 0.0  # finite ones below; NaN compares False
        finite = np.isfinite(depth_in)
        if finite.all():
            negative = bool(depth_in.min() < 0.0)
        else:
            issues.append("nan_depth")
            returns &= finite
            negative = bool((finite & (depth_in < 0.0)).any())
        depth = np.where(returns, depth_in, np.float32(0.0))
        if negative:
            issues.append("negative_depth")
        max_range = max(s.depth_cutoff, s.icp.max_range) if s.localise else s.depth_cutoff
        valid = returns & (depth_in <= max_range)  # valid_depth(depth, max_range)
        if not valid.any():
            issues.append("no_valid_depth")

        # base-frame points: depth times the pixel's base-frame ray, plus the mount offset
        points_base = ray_points(
            depth, self._base_rays(camera), camera.T_base_camera[:3, 3].astype(np.float32)
        )
        labels = self.segmenter.label(
            SegmenterInput(
                rgb=rgb,
                depth=depth,
                valid=valid,
                points_base=points_base,
                instance=instance,
                instances=frame.instances,
            )
        )
        issues += labels.issues

        # --- localisation ----------------------------------------------------------------
        icp: IcpResult | None = None
        n_static = 0
        if not s.localise:
            pose, loc, reason = odom, "odometry", "localisation_off"
        else:
            source = self._static_source(labels, depth, valid, points_base)
            n_static = len(source)
            icp = localise(source, prediction, self.static_map, s.icp)
            if icp.ok:
                pose, loc, reason = icp.pose, "registered", icp.reason
                self.correction = pose @ odom.inverse()
            else:
                pose, loc, reason = prediction, "odometry", icp.reason
            if n_static:
                world = pose.apply(source)
                if not icp.ok:  # the prediction may be off: only extend the map
                    world = world[self.static_map.unmapped(world, s.static_map.unregistered_margin)]
                self.static_map.insert(world, self.frames)

        # --- observations ----------------------------------------------------------------
        T_world_base = pose.matrix()
        obs_mask = valid & (depth <= s.depth_cutoff)
        segments, seg_label = build_segments(
            labels,
            points_base,
            obs_mask,
            s.voxel_size,
            s.min_segment_points,
            T_world_base,
            s.class_table,
        )
        observation = ObservationData(
            T_world_camera=T_world_base @ camera.T_base_camera,
            depth=np.where(obs_mask, depth, np.float32(0.0)),
            instance=seg_label,
            segments=segments,
        )
        loc_t: Localisation = "registered" if loc == "registered" else "odometry"
        return PerceptionResult(pose, loc_t, reason, tuple(issues), observation, icp, n_static)

    def _static_source(
        self, labels: Labels, depth: Float32Array, valid: BoolArray, points_base: Float32Array
    ) -> FloatArray:
        """Cell means (float64 (N,2), base frame) of the pixels localisation may use."""
        s = self.settings
        if not labels.classes:
            return np.zeros((0, 2))
        top = max(labels.classes)
        use = np.zeros(top + 2, dtype=bool)  # index label + 1; label -1 -> False
        for i, name in labels.classes.items():
            use[i + 1] = s.use_all_points or s.class_table.stationarity(name) == 1
        z = points_base[..., 2]
        m = valid & (depth <= s.icp.max_range) & (z >= s.icp.min_height) & (z <= s.icp.max_height)
        # the classes, on fewer pixels: use[clip(label, -1, top) + 1]
        m[m] = use.take(np.add(labels.label[m], 1, dtype=np.intp), mode="clip")
        xy = block_footprints(
            points_base,
            depth,
            m,
            s.icp.block_rows,
            s.icp.block_cols,
            s.icp.block_tolerance,
            s.icp.block_min_pixels,
        )
        if len(xy) == 0:
            return np.zeros((0, 2))
        _, means, _ = cell_average(xy, s.icp.cell_size)
        return means
