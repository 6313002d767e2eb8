"""Building blocks of the viewer channels: frames, timestamps, planar poses, E[v] colours."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from foxglove.messages import (
    Color,
    CubePrimitive,
    KeyValuePair,
    Pose,
    Quaternion,
    SceneEntity,
    SceneEntityDeletion,
    SceneEntityDeletionType,
    SceneUpdate,
    TextPrimitive,
    Timestamp,
    Vector3,
)

WORLD, BASE, BASE_EST, CAMERA = "world", "base", "base_est", "camera"
PRUNE_EV = 0.4
HISTORY = 2000
"""Poses kept in a PosesInFrame path (the newest)."""

View = tuple[str, Any]
"""(topic below ``<ns>/viewer/``, a foxglove message)."""


def stamp(t: float) -> Timestamp:
    """A Foxglove Timestamp of ``t`` seconds (>= 0)."""
    t = max(float(t), 0.0)
    sec = math.floor(t)
    return Timestamp(sec, min(round((t - sec) * 1e9), 999_999_999))


def yaw_quaternion(theta: float) -> Quaternion:
    """The quaternion of a rotation by ``theta`` rad about z."""
    return Quaternion(x=0.0, y=0.0, z=math.sin(theta / 2), w=math.cos(theta / 2))


def matrix_quaternion(r: np.ndarray) -> Quaternion:
    """Quaternion of a 3x3 rotation matrix."""
    x, y, z, w = quaternion_xyzw(r)
    return Quaternion(x=x, y=y, z=z, w=w)


def quaternion_xyzw(r: np.ndarray) -> tuple[float, float, float, float]:
    """(x, y, z, w) of a 3x3 rotation matrix (Shepperd's method, w >= 0)."""
    m = np.asarray(r, dtype=np.float64)
    tr = float(m[0, 0] + m[1, 1] + m[2, 2])
    if tr > 0.0:
        s = math.sqrt(tr + 1.0) * 2
        w, x = 0.25 * s, (m[2, 1] - m[1, 2]) / s
        y, z = (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = math.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2]) * 2
        w, x = (m[2, 1] - m[1, 2]) / s, 0.25 * s
        y, z = (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s
    elif m[1, 1] > m[2, 2]:
        s = math.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2]) * 2
        w, x = (m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s
        y, z = 0.25 * s, (m[1, 2] + m[2, 1]) / s
    else:
        s = math.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1]) * 2
        w, x = (m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s
        y, z = (m[1, 2] + m[2, 1]) / s, 0.25 * s
    if w < 0:
        w, x, y, z = -w, -x, -y, -z
    return float(x), float(y), float(z), float(w)


def planar_pose(x: float, y: float, theta: float, z: float = 0.0) -> Pose:
    """A Pose at (x, y, z) m with heading ``theta`` rad about z."""
    return Pose(position=Vector3(x=x, y=y, z=z), orientation=yaw_quaternion(theta))


def consistency_rgb(ev: float) -> tuple[float, float, float]:
    """Red at E[v] <= 0.4 (pruning) through yellow (0.7) to green at 1.0."""
    u = min(max((ev - PRUNE_EV) / (1.0 - PRUNE_EV), 0.0), 1.0)
    return min(1.0, 2.0 * (1.0 - u)), min(1.0, 2.0 * u), 0.1


def consistency_color(ev: float, alpha: float = 0.6) -> Color:
    """The colour of consistency ``ev`` (red at the pruning threshold, green at 1)."""
    r, g, b = consistency_rgb(ev)
    return Color(r=r, g=g, b=b, a=alpha)


def labelled_box(
    ts: Timestamp,
    entity: str,
    pose: Pose,
    size: Vector3,
    color: Color,
    label: Vector3,
    text: str,
    font_size: float,
    text_color: Color,
    metadata: dict[str, str],
) -> SceneEntity:
    """A box (world frame: ``pose`` its centre, ``size`` its edges, m) with a text above it.

    The text stands upright at ``label`` (world frame, m), ``font_size`` px whatever the
    zoom; ``metadata`` becomes the entity's key-value pairs, in order.
    """
    return SceneEntity(
        timestamp=ts,
        frame_id=WORLD,
        id=entity,
        cubes=[CubePrimitive(pose=pose, size=size, color=color)],
        texts=[
            TextPrimitive(
                pose=Pose(position=label, orientation=yaw_quaternion(0.0)),
                billboard=True,
                font_size=font_size,
                scale_invariant=True,
                color=text_color,
                text=text,
            )
        ],
        metadata=[KeyValuePair(key=k, value=v) for k, v in metadata.items()],
    )


def replace_all(ts: Timestamp, entities: list[SceneEntity]) -> SceneUpdate:
    """A SceneUpdate that deletes every earlier entity, then adds ``entities``."""
    return SceneUpdate(
        deletions=[SceneEntityDeletion(timestamp=ts, type=SceneEntityDeletionType.All)],
        entities=entities,
    )
