"""Delta, the average TSDF difference between a reconstruction and a new observation.

Delta (metres, >= 0) is the larger of two directed mean distances, each averaged over
what both the reconstruction and the observation can speak about (a term with nothing to
average is left out); the larger of the two directed means is the modified Hausdorff
distance of Dubuisson and Jain, here with the TSDF standing in for one point set:

forward
    At the segment's new surface points that fall in observed voxels of the object's
    TSDF: ``min(|M(p)|, distance to the nearest surface voxel)`` where ``M(p)``
    (trilinear) lies inside the truncation band (a projective TSDF overstates distances
    near silhouettes and grazing faces, the nearest surface voxel does not); where it
    does not (observed free space, or deep inside), the distance to the nearest surface
    voxel, capped at Delta_max. Points in never-observed space (a side seen for
    the first time, a wall's new stretch) are left out.
reverse
    At the reconstruction's surface voxels that the camera sees now (in the image, within
    range, not occluded by nearer depth): the distance to the nearest new point minus the
    voxel's own ``|M(v)|`` (its offset from the surface), clipped at 0, capped at
    Delta_max. This catches an object that moved away from where it was seen, which the
    forward term cannot (its new points may lie in never-observed space).

A term counts only with enough support (``min_delta_points`` points, ``min_delta_voxels``
voxels), so a sliver of an object at the image border cannot decide its fate. An
unchanged object gives Delta near the depth noise; a moved one gives a Delta that grows
with the displacement instead of saturating at the truncation distance.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from services.foundation.arrays import BoolArray, FloatArray

from .config import MapperSettings
from .fusion import TsdfVolume
from .observation import FrameObservation, project


@dataclass(frozen=True)
class DeltaMeasurement:
    """Result of :func:`measure_delta`; means in metres, counts of points/voxels used."""

    delta: float | None
    """Larger of the available terms; None when neither term had anything to average."""
    forward_mean: float | None
    n_forward: int
    reverse_mean: float | None
    n_reverse: int


def _tree(points: FloatArray) -> cKDTree:
    """A k-d tree for exact nearest-neighbour distances.

    Sliding-midpoint splits without shrunk node boxes build in half the time of the default and
    find the same nearest
    distances (a query is exact whatever the splits).
    """
    return cKDTree(points, balanced_tree=False, compact_nodes=False)


def stride_subsample(points: FloatArray, max_points: int) -> FloatArray:
    """At most ``max_points`` rows of (N,3), evenly strided (deterministic)."""
    n = points.shape[0]
    if n <= max_points:
        return points
    idx = np.linspace(0, n - 1, max_points).astype(np.int64)
    return points[idx]


def visible_mask(
    points: FloatArray, frame: FrameObservation, depth_range: float, occlusion_margin: float
) -> BoolArray:
    """Which world points (N,3) the camera sees.

    Seen: in the image, z within depth_range, and not behind the measured depth by more than
    ``occlusion_margin`` (a pixel with no
    return counts as seen through).
    """
    proj = project(points, frame.camera, frame.T_world_camera)
    d = frame.depth[proj.row, proj.col].astype(np.float64)
    unoccluded = (d == 0.0) | (d >= proj.z - occlusion_margin)
    result: BoolArray = proj.inside & (proj.z <= depth_range) & unoccluded
    return result


def measure_delta(
    tsdf: TsdfVolume, points: FloatArray, frame: FrameObservation, settings: MapperSettings
) -> DeltaMeasurement:
    """Delta of an object's reconstruction against its new segment.

    ``tsdf``: the object's volume (its reference layer is compared); ``points``: (N,3)
    world, metres, the segment seen in ``frame``; ``settings``: its ``delta_max``,
    ``depth_range``, ``occlusion_margin``, ``max_delta_points``, ``min_delta_points`` and
    ``min_delta_voxels`` are used. See the module docstring.
    """
    delta_max = settings.delta_max
    min_points, min_voxels = settings.min_delta_points, settings.min_delta_voxels
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    pts = stride_subsample(pts, settings.max_delta_points)
    surface_idx = tsdf.surface_index(reference=True)
    surface = tsdf.voxel_centres(surface_idx)
    if surface.shape[0] == 0 or pts.shape[0] == 0:
        return DeltaMeasurement(None, None, 0, None, 0)
    surface_tree = _tree(surface)

    # forward: new points against the reconstruction
    values, observed = tsdf.evaluate(pts, reference=True)
    band_limit = tsdf.truncation - 0.5 * tsdf.voxel_size
    known = pts[observed]
    known_values = np.abs(values[observed])
    if known.shape[0]:
        nn, _ = surface_tree.query(known, k=1)
        far = known_values >= band_limit
        known_values = np.where(far, np.minimum(nn, delta_max), np.minimum(known_values, nn))
    n_forward = int(known_values.size)
    forward_mean = float(known_values.mean()) if n_forward >= min_points else None

    # reverse: the visible reconstructed surface against the new points
    vis = visible_mask(surface, frame, settings.depth_range, settings.occlusion_margin)
    reverse_mean: float | None = None
    n_reverse = int(np.count_nonzero(vis))
    if n_reverse >= min_voxels:
        point_tree = _tree(pts)
        nn, _ = point_tree.query(surface[vis], k=1)
        vi = surface_idx[vis]
        offset = np.abs(tsdf.ref_distance[vi[:, 0], vi[:, 1], vi[:, 2]].astype(np.float64))
        reverse_mean = float(np.minimum(np.maximum(nn - offset, 0.0), delta_max).mean())

    terms = [m for m in (forward_mean, reverse_mean) if m is not None]
    delta = max(terms) if terms else None
    return DeltaMeasurement(delta, forward_mean, n_forward, reverse_mean, n_reverse)
