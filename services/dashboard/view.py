"""The viser scene and panels of the dashboard: the composition of its layers.

:class:`DashboardView` lays out the floor, the tabs and their elements, and hands each
:class:`~services.dashboard.layer.Layer` the scene and the elements it draws into. The
node's render loop calls :meth:`DashboardView.render` with the state; each layer redraws
only what changed, at most at its own rate. GUI callbacks (viser's threads) only build a
message and hand it to :class:`~services.dashboard.control_panel.Actions`.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence

import numpy as np
import viser

from services.dashboard import panels
from services.dashboard.camera import FrustumLayer, ImageLayer
from services.dashboard.config import DashboardSettings
from services.dashboard.control_panel import Actions, ControlPanel
from services.dashboard.grid import GridLayer
from services.dashboard.layer import Canvas, Clock, Layer, Text
from services.dashboard.objects import CloudLayer, LibraryLayer, TruthBoxesLayer
from services.dashboard.poses import PathsLayer, RobotLayer
from services.dashboard.route import GoalLayer, path_layer, plan_layer
from services.dashboard.state import DashboardState
from services.dashboard.status import PanelsLayer, PlotsLayer, empty_plot


class DashboardView:
    """The scene layers, the panels and the controls on one viser server."""

    def __init__(
        self, server: viser.ViserServer, settings: DashboardSettings, actions: Actions
    ) -> None:
        self.server = server
        self.settings = settings
        self.on_layer: Callable[[str, int, float], None] | None = None
        """Called after a layer's scene update was handed to viser, with the layer name
        (``"heat"``, ``"library"``, ``"cloud"``), the ``seq`` of the message it shows and
        ``time.time()`` then (wall s); the benchmark measures latency with it."""
        scene, gui = server.scene, server.gui
        scene.set_up_direction("+z")
        floor = scene.add_grid(
            "/floor",
            width=settings.floor_size,
            height=settings.floor_size,
            cell_size=0.5,
            section_size=1.0,
            plane="xy",
            position=(0.0, 0.0, 0.0),
        )
        self.robot = RobotLayer(server, floor, settings)

        gui.configure_theme(control_width="large", show_share_button=False)
        gui.add_markdown("**semnav dashboard**: the perception-action loop, live")
        tabs = gui.add_tab_group()
        with tabs.add_tab("Overview"):
            md_controller = Text(gui.add_markdown(panels.controller_markdown(None, None, [])))
            md_objects = Text(gui.add_markdown(panels.objects_markdown(None)))
            md_cbf = Text(gui.add_markdown(panels.cbf_markdown(None, None, -1)))
            gui.add_html(panels.legend_html())
            md_events = Text(gui.add_markdown(panels.events_markdown([])))
        with tabs.add_tab("Controls"):
            self.controls = ControlPanel(gui, settings, actions)
        with tabs.add_tab("Health"):
            md_health = Text(gui.add_markdown("_no status yet_"))
            md_streams = Text(gui.add_markdown(""))
        with tabs.add_tab("Camera"):
            md_camera = Text(gui.add_markdown(f"**Camera**: {panels.NO_DATA}"))
            blank = np.full((48, 64, 3), 235, dtype=np.uint8)
            img_rgb = gui.add_image(blank, label="RGB", format="jpeg", visible=False)
            img_depth = gui.add_image(blank, label="depth", format="jpeg", visible=False)
        with tabs.add_tab("Plots"):
            img_consistency = gui.add_image(
                empty_plot(settings, "consistency E[v]", "E[v]"), label=None, format="png"
            )
            img_clearance = gui.add_image(
                empty_plot(settings, "clearance (truth)", "m"), label=None, format="png"
            )

        canvas = Canvas(scene, settings, self._pushed)
        self.paths = PathsLayer(scene)
        self.frustum = FrustumLayer(scene)
        self.truth_boxes = TruthBoxesLayer(scene)
        self.plan = plan_layer(canvas)
        self.path = path_layer(canvas)
        self.goal = GoalLayer(canvas)
        self.cloud = CloudLayer(canvas)
        self.library = LibraryLayer(canvas, md_objects)
        self.grid = GridLayer(canvas, md_cbf)
        self.images = ImageLayer(canvas, md_camera, img_rgb, img_depth)
        self.panels = PanelsLayer(settings, md_controller, md_events, md_health, md_streams)
        self.plots = PlotsLayer(settings, img_consistency, img_clearance)
        self.layers: tuple[Layer, ...] = (
            self.robot,
            self.paths,
            self.frustum,
            self.truth_boxes,
            self.plan,
            self.path,
            self.goal,
            self.controls,
            self.cloud,
            self.library,
            self.grid,
            self.images,
            self.panels,
            self.plots,
        )
        """Every layer, in drawing order."""

    @property
    def renders(self) -> dict[str, int]:
        """How often each layer was rebuilt, by layer name (for tests and the benchmark)."""
        return {layer.name: layer.renders for layer in self.layers if layer.renders}

    def render(
        self, state: DashboardState, now: float | None = None, now_wall: float | None = None
    ) -> None:
        """Update every layer whose streams changed (each at most at its own rate).

        Args:
            state: the dashboard's state model.
            now: monotonic time, s (default ``time.monotonic()``).
            now_wall: wall time, s (default ``time.time()``).
        """
        clock = Clock(
            time.monotonic() if now is None else now, time.time() if now_wall is None else now_wall
        )
        for layer in self.layers:
            layer.update(state, clock)

    def on_scene_click(self, ray_origin: Sequence[float], ray_direction: Sequence[float]) -> None:
        """A click in the scene: send a goal where the ray meets the floor."""
        self.controls.on_scene_click(ray_origin, ray_direction)

    def enable_click(self) -> None:
        """Register the scene click callback (viser thread -> :meth:`on_scene_click`)."""

        @self.server.scene.on_click()
        def _(event: viser.SceneClickEvent) -> None:
            self.controls.guard(
                "click", lambda: self.on_scene_click(event.ray_origin, event.ray_direction)
            )

    def _pushed(self, layer: str, seq: int) -> None:
        if self.on_layer is not None:
            self.on_layer(layer, seq, time.time())
