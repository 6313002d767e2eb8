"""Object layers: the true boxes, perception's observed points, the mapper's library.

World frame x, y on the floor, z up (m). Point clouds are subsampled to the settings'
maximum so that the browser stays responsive.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import viser
from numpy.typing import NDArray

from schemas.messages import GroundTruth, ObjectLibrary, Observations
from services.dashboard import colors, geometry, panels, surface
from services.dashboard.layer import (
    Canvas,
    Clock,
    Points,
    Segments,
    Stream,
    StreamLayer,
    Text,
    remove_all,
)
from services.dashboard.state import DashboardState


class TruthBoxesLayer:
    """The objects' true boxes (grey wireframes), redrawn only when one of them moved."""

    name = "truth_boxes"

    def __init__(self, scene: viser.SceneApi) -> None:
        self.renders = 0
        self._truths = Stream("sim/truth", GroundTruth)
        self._boxes = Segments(scene, "/truth/boxes", (150, 150, 150), 0.01)
        self._key: tuple[Any, ...] = ()

    def update(self, state: DashboardState, clock: Clock) -> None:
        """Redraw the boxes when the truth changed and some box moved."""
        truth = self._truths.fresh(state, clock.now)
        if truth is None:
            return
        key = tuple((o.name, *o.position, o.heading, *o.size) for o in truth.objects)
        if key == self._key:
            return
        self._key = key
        edges = [geometry.box_edges(o.position, o.heading, o.size) for o in truth.objects]
        seg = np.concatenate(edges) if edges else np.zeros((0, 2, 3), np.float32)
        self._boxes.draw(seg)
        self.renders += 1


class CloudLayer(StreamLayer[Observations]):
    """Perception's observed points, coloured by class, at most ``cloud_rate`` Hz."""

    name = "cloud"

    def __init__(self, canvas: Canvas) -> None:
        rate = canvas.settings.cloud_rate
        super().__init__(canvas, Stream("perception/observations", Observations, rate))
        self._points = Points(canvas.scene, "/observations", 0.03)

    def draw(self, obs: Observations) -> None:
        """Redraw the points of the newest observations."""
        segs = [s for s in obs.segments if s.points.shape[0] > 0]
        if not segs:
            self._points.draw(np.zeros((0, 3), np.float32), np.zeros((0, 3), np.uint8))
            return
        pts = np.concatenate([s.points for s in segs])
        cols = colors.class_colors([s.class_name for s in segs], [s.points.shape[0] for s in segs])
        idx = surface.subsample_indices(pts.shape[0], self.settings.max_cloud_points)
        self._points.draw(pts[idx], cols[idx])
        self.pushed(obs.seq)


class LibraryLayer(StreamLayer[ObjectLibrary]):
    """The mapper's objects: TSDF surfaces coloured by consistency, labels, and the table."""

    name = "library"

    def __init__(self, canvas: Canvas, table: Text) -> None:
        rate = canvas.settings.library_rate
        super().__init__(canvas, Stream("mapper/objects", ObjectLibrary, rate))
        self.table = table
        self._surface = Points(canvas.scene, "/objects/surface", 0.04)
        self.labels: list[Any] = []

    def draw(self, lib: ObjectLibrary) -> None:
        """Redraw the surfaces, labels and table of the newest library."""
        all_pts: list[NDArray[np.float32]] = []
        all_cols: list[NDArray[np.uint8]] = []
        remove_all(self.labels)
        for o in lib.objects:
            t = o.tsdf
            pts = surface.tsdf_surface_points(t.origin, t.voxel_size, t.distance, t.weight)
            all_pts.append(pts)
            all_cols.append(
                np.repeat(
                    colors.consistency_colors(np.array([o.consistency])), pts.shape[0], axis=0
                )
            )
            top = float(pts[:, 2].max()) if pts.shape[0] else o.position[2]
            self.labels.append(
                self.scene.add_label(
                    f"/objects/labels/{o.id}",
                    f"#{o.id} {o.class_name} E[v]={o.consistency:.2f}",
                    position=(o.position[0], o.position[1], top + 0.15),
                )
            )
        pts = np.concatenate(all_pts) if all_pts else np.zeros((0, 3), np.float32)
        cols = np.concatenate(all_cols) if all_cols else np.zeros((0, 3), np.uint8)
        idx = surface.subsample_indices(pts.shape[0], self.settings.max_surface_points)
        self._surface.draw(pts[idx], cols[idx])
        self.table.content = panels.objects_markdown(lib)
        self.pushed(lib.seq)
