"""Viewer channels of the map and the plans: objects coloured by E[v], the CBF grid, paths.

See :mod:`.viewer` for the topics, types and frames.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from foxglove.messages import (
    Color,
    Grid,
    LinePrimitive,
    LinePrimitiveLineType,
    PackedElementField,
    PackedElementFieldNumericType,
    Point3,
    Pose,
    Quaternion,
    SceneEntity,
    SceneUpdate,
    Timestamp,
    Vector2,
    Vector3,
)

from schemas.messages import (
    CbfGrid,
    MappedObject,
    Message,
    ObjectLibrary,
    Plan,
)
from services.recorder.viewer_basics import (
    WORLD,
    View,
    consistency_color,
    labelled_box,
    planar_pose,
    replace_all,
    stamp,
)


def object_box(o: MappedObject) -> tuple[np.ndarray, np.ndarray] | None:
    """The box of a mapped object's observed near-surface voxels.

    Centre (3,) in the world and size (3,) in the object's frame of the object's
    near-surface observed voxels, or None if it has none.
    """
    t = o.tsdf
    near = (np.abs(t.distance) <= t.voxel_size) & (t.weight > 0)
    idx = np.argwhere(near)
    if idx.size == 0:
        return None
    pts = np.asarray(t.origin) + idx * t.voxel_size  # voxel centres, world
    c, s = math.cos(o.heading), math.sin(o.heading)
    rel = pts - np.asarray(o.position)
    local = np.stack(
        [c * rel[:, 0] + s * rel[:, 1], -s * rel[:, 0] + c * rel[:, 1], rel[:, 2]], axis=1
    )
    lo = local.min(axis=0) - t.voxel_size / 2
    hi = local.max(axis=0) + t.voxel_size / 2
    mid = (lo + hi) / 2
    centre = np.asarray(o.position) + np.array(
        [c * mid[0] - s * mid[1], s * mid[0] + c * mid[1], mid[2]]
    )
    return centre, hi - lo


def library_views(lib: ObjectLibrary) -> list[View]:
    """Every mapped object as a box coloured by E[v], with a label.

    Every mapped object as a box coloured by E[v] with a label (id, class, E[v],
    static/dynamic); the update replaces all earlier objects.
    """
    ts = stamp(lib.stamp)
    entities = []
    for o in lib.objects:
        box = object_box(o)
        if box is None:
            continue
        centre, size = box
        kind = "static" if o.stationarity == 1 else "dynamic"
        entities.append(
            labelled_box(
                ts,
                f"object/{o.id}",
                planar_pose(float(centre[0]), float(centre[1]), o.heading, float(centre[2])),
                Vector3(x=float(size[0]), y=float(size[1]), z=float(size[2])),
                consistency_color(o.consistency),
                Vector3(
                    x=float(centre[0]), y=float(centre[1]), z=float(centre[2] + size[2] / 2 + 0.3)
                ),
                f"#{o.id} {o.class_name} ({kind}) E[v]={o.consistency:.2f}",
                16.0,
                Color(r=1, g=1, b=1, a=1),
                {
                    "consistency": f"{o.consistency:.4f}",
                    "class": o.class_name,
                    "stationarity": str(o.stationarity),
                    "n_observations": str(o.n_observations),
                },
            )
        )
    return [("objects", replace_all(ts, entities))]


def grid_views(g: CbfGrid) -> list[View]:
    """The CBF as a Foxglove Grid on the floor.

    The CBF as a Grid on the floor: per cell ``h`` (float32, m-like) and ``object``
    (int32, -1 none); row iy, column ix, the grid's corner half a cell before the centre
    of cell [0,0].
    """
    ny, nx = g.h.shape
    cells = np.empty((ny, nx), dtype=[("h", "<f4"), ("object", "<i4")])
    cells["h"], cells["object"] = g.h, g.object_id
    res = g.resolution
    corner = Pose(
        position=Vector3(x=g.origin[0] - res / 2, y=g.origin[1] - res / 2, z=0.0),
        orientation=Quaternion(x=0.0, y=0.0, z=0.0, w=1.0),
    )
    grid = Grid(
        timestamp=stamp(g.stamp),
        frame_id=WORLD,
        pose=corner,
        column_count=nx,
        cell_size=Vector2(x=res, y=res),
        row_stride=8 * nx,
        cell_stride=8,
        fields=[
            PackedElementField(name="h", offset=0, type=PackedElementFieldNumericType.Float32),
            PackedElementField(name="object", offset=4, type=PackedElementFieldNumericType.Int32),
        ],
        data=cells.tobytes(),
    )
    return [("cbf/grid", grid)]


def line_update(
    ts: Timestamp,
    entity: str,
    points: Sequence[tuple[float, float, float]],
    color: Color,
    thickness: float = 0.04,
) -> SceneUpdate:
    """A SceneUpdate with one line strip ``points`` (world frame, m) named ``name``."""
    line = LinePrimitive(
        type=LinePrimitiveLineType.LineStrip,
        pose=Pose(
            position=Vector3(x=0.0, y=0.0, z=0.0),
            orientation=Quaternion(x=0.0, y=0.0, z=0.0, w=1.0),
        ),
        thickness=thickness,
        scale_invariant=False,
        points=[Point3(x=x, y=y, z=z) for x, y, z in points],
        color=color,
    )
    return SceneUpdate(
        entities=[SceneEntity(timestamp=ts, frame_id=WORLD, id=entity, lines=[line])]
    )


def plan_views(p: Plan) -> list[View]:
    """The MPC's predicted states as a green line 5 cm above the floor."""
    pts = [(float(x), float(y), 0.05) for x, y in np.asarray(p.states)[:, :2]]
    return [("plan", line_update(stamp(p.stamp), "plan", pts, Color(r=0.1, g=0.9, b=0.2, a=1.0)))]


def path_points(msg: Message) -> np.ndarray | None:
    """The (N,2+) float array of a path message, or None.

    The (N,2+) float array of a path message: its first 2-D float field with 2 or 3
    columns (x, y[, theta or z]); None if it has none.
    """
    for name in type(msg).model_fields:
        v = getattr(msg, name)
        if (
            isinstance(v, np.ndarray)
            and v.ndim == 2
            and v.dtype.kind == "f"
            and v.shape[1] in (2, 3)
        ):
            return v
    return None


def path_views(msg: Message) -> list[View]:
    """A global path as a blue line 3 cm above the floor.

    A global path (any message with an (N,2|3) float array, e.g. ``planner/path``)
    as a blue line 3 cm above the floor.
    """
    pts = path_points(msg)
    if pts is None:
        return []
    line = [(float(x), float(y), 0.03) for x, y in np.asarray(pts)[:, :2]]
    return [
        (
            "path",
            line_update(stamp(msg.stamp), "path", line, Color(r=0.2, g=0.5, b=1.0, a=1.0), 0.03),
        )
    ]
