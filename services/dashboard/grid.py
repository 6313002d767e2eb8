"""The CBF grid layer: the h heat map, its zero and cutoff contours, and object regions.

The grid lies on the floor (world frame, m); contours are drawn just above it.
"""

from __future__ import annotations

from typing import Any

from schemas.messages import CbfGrid
from services.dashboard import colors, contours, panels
from services.dashboard.layer import Canvas, Segments, Stream, StreamLayer, Text, remove_all

Z_HEAT = 0.004  # m, heat map just above the floor grid
Z_CONTOUR = 0.015  # m


class GridLayer(StreamLayer[CbfGrid]):
    """The newest CbfGrid: heat map, contours, region labels and the CBF panel."""

    name = "heat"

    def __init__(self, canvas: Canvas, panel: Text) -> None:
        super().__init__(canvas, Stream("cbf/grid", CbfGrid, canvas.settings.heatmap_rate))
        self.panel = panel
        scene = canvas.scene
        self._zero = Segments(scene, "/cbf/zero", colors.ZERO_CONTOUR_COLOR, 0.04)
        self._cutoff = Segments(scene, "/cbf/cutoff", colors.CUTOFF_CONTOUR_COLOR, 0.03)
        self._regions = Segments(scene, "/cbf/regions", (120, 120, 120), 0.01)
        self.region_labels: list[Any] = []

    def draw(self, grid: CbfGrid) -> None:
        """Redraw everything of the newest grid (at most ``heatmap_rate`` Hz)."""
        p = grid.params
        ny, nx = grid.h.shape
        res = grid.resolution
        origin = (grid.origin[0], grid.origin[1])
        img = colors.h_heatmap(
            grid.h, p.cutoff, max(p.bias * p.lambda_s, p.bias), self.settings.heatmap_alpha
        )
        cx = origin[0] + 0.5 * (nx - 1) * res
        cy = origin[1] + 0.5 * (ny - 1) * res
        self.scene.add_image(
            "/cbf/heat",
            img,
            render_width=nx * res,
            render_height=ny * res,
            format="png",
            position=(cx, cy, Z_HEAT),
            cast_shadow=False,
            receive_shadow=False,
        )
        zero = contours.marching_squares(grid.h, 0.0, origin, res)
        cut = contours.marching_squares(
            grid.h, contours.cutoff_level(grid.h, p.cutoff), origin, res
        )
        self._zero.draw(contours.segments_3d(zero, Z_CONTOUR))
        self._cutoff.draw(contours.segments_3d(cut, Z_CONTOUR))
        mask = grid.h < p.cutoff - colors.cutoff_tolerance(p.cutoff)
        bounds = contours.region_boundaries(grid.object_id, mask, origin, res)
        self._regions.draw(contours.segments_3d(bounds, Z_CONTOUR))
        remove_all(self.region_labels)
        self.region_labels += [
            self.scene.add_label(
                f"/cbf/labels/{r.object_id}",
                f"region #{r.object_id}",
                position=(r.x, r.y, 0.05),
                font_screen_scale=0.8,
            )
            for r in contours.region_labels(grid.object_id, grid.h, p.cutoff, origin, res)
        ]
        self.panel.content = panels.cbf_markdown(
            p.model_dump(), grid.mode, grid.library_seq, grid.degraded, grid.library_stamp
        )
        self.pushed(grid.seq)
