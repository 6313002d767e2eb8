"""The viser scene and panels of the dashboard (the only module that draws).

:class:`DashboardView` owns every scene node and GUI element. The node's render loop
calls :meth:`DashboardView.render` with the state; each layer compares the state's
stream version with the one it drew last and respects its own maximum rate, so a
layer is rebuilt only when its data changed and heavy layers stay decimated. GUI
callbacks (viser's threads) only build a message and hand it to :class:`Actions`.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable, Sequence
from typing import Any, Protocol

import numpy as np
import viser
from numpy.typing import NDArray

from schemas.messages import (
    CameraInfo,
    CbfGrid,
    Frame,
    Goal,
    GroundTruth,
    ObjectLibrary,
    Observations,
    Path,
    Plan,
    PoseEstimate,
    SettingsUpdate,
    SimControl,
    VelocityCommand,
)
from services.dashboard import colors, contours, geometry, panels, plots, surface
from services.dashboard.config import DashboardSettings
from services.dashboard.controls import (
    CBF_RANGES,
    CHOICES,
    CONTROLLER_RANGES,
    goal_from_click,
    goal_message,
    settings_update,
    sim_control,
)
from services.dashboard.health import health_markdown
from services.dashboard.state import EVENT_STREAM, STATE_STREAMS, STATUS_STREAM, DashboardState
from services.foundation.se2 import planar_matrix

log = logging.getLogger("semnav.dashboard")

Z_HEAT = 0.004  # m, heat map just above the floor grid
Z_CONTOUR = 0.015  # m
Z_PATH = 0.02  # m
Z_PLAN = 0.05  # m
Z_GLOBAL = 0.035  # m
TRUTH_PATH_COLOR = (20, 20, 20)
ESTIMATE_PATH_COLOR = (40, 90, 230)
ODOMETRY_PATH_COLOR = (170, 170, 170)
PLAN_COLOR = (0, 170, 60)
GLOBAL_PATH_COLOR = (140, 60, 200)
ROBOT_COLOR = (60, 60, 70)
GOAL_COLOR = (150, 0, 200)


class Actions(Protocol):
    """What the controls can do (the node implements it by publishing on the bus)."""

    def send_goal(self, goal: Goal) -> None:
        """Publish a goal."""
        ...

    def send_settings(self, update: SettingsUpdate) -> None:
        """Publish a live settings update."""
        ...

    def send_sim_control(self, control: SimControl) -> None:
        """Publish a simulation control."""
        ...

    def report_error(self, where: str, exc: BaseException) -> None:
        """Count and report a failed control."""
        ...


class _Rate:
    """Allows an action at most ``rate`` times per second (monotonic time)."""

    def __init__(self, rate: float) -> None:
        self.period = 1.0 / rate
        self.last = -math.inf

    def due(self, now: float) -> bool:
        if now - self.last >= self.period:
            self.last = now
            return True
        return False


class _Text:
    """A markdown element that is only re-sent when its text changed."""

    def __init__(self, handle: Any) -> None:
        self.handle = handle
        self._content: str = handle.content

    @property
    def content(self) -> str:
        return self._content

    @content.setter
    def content(self, text: str) -> None:
        if text != self._content:
            self._content = text
            self.handle.content = text


class DashboardView:
    """The scene layers, the panels and the controls on one viser server."""

    def __init__(
        self, server: viser.ViserServer, settings: DashboardSettings, actions: Actions
    ) -> None:
        self.server = server
        self.settings = settings
        self.actions = actions
        self.scene = server.scene
        self.gui = server.gui
        self._drawn: dict[str, int] = {}
        self._nodes: dict[str, Any] = {}
        self._labels: list[Any] = []
        self._region_labels: list[Any] = []
        self._rates = {
            "heat": _Rate(settings.heatmap_rate),
            "library": _Rate(settings.library_rate),
            "cloud": _Rate(settings.cloud_rate),
            "image": _Rate(settings.image_rate),
            "plot": _Rate(settings.plot_rate),
            "panel": _Rate(settings.panel_rate),
        }
        self._truth_boxes_key: tuple[Any, ...] = ()
        self._camera_framed = False
        self.on_layer: Callable[[str, int, float], None] | None = None
        """Called after a layer's scene update was handed to viser, with the layer name
        (``"heat"``, ``"library"``, ``"cloud"``), the ``seq`` of the message it shows and
        ``time.time()`` then (wall s); the benchmark measures latency with it."""
        self.renders: dict[str, int] = {}
        """How often each layer was rebuilt (for tests and the benchmark)."""
        self._build_scene()
        self._build_gui()

    # -- construction ---------------------------------------------------------------
    def _build_scene(self) -> None:
        s = self.settings
        self.scene.set_up_direction("+z")
        self.floor = self.scene.add_grid(
            "/floor",
            width=s.floor_size,
            height=s.floor_size,
            cell_size=0.5,
            section_size=1.0,
            plane="xy",
            position=(0.0, 0.0, 0.0),
        )
        self.robot = self.scene.add_frame("/robot", show_axes=False, visible=False)
        r = s.robot_radius
        self.scene.add_cylinder(
            "/robot/body",
            radius=r,
            height=0.2,
            color=ROBOT_COLOR,
            position=(0.0, 0.0, 0.1),
            wxyz=(math.cos(math.pi / 4), math.sin(math.pi / 4), 0.0, 0.0),
        )
        self.scene.add_line_segments(
            "/robot/heading",
            np.array([[[0.0, 0.0, 0.22], [r + 0.25, 0.0, 0.22]]]),
            (255, 200, 0),
            thickness=0.05,
        )
        self.estimate = self.scene.add_frame("/estimate", show_axes=False, visible=False)
        ring = np.array([[math.cos(a), math.sin(a)] for a in np.linspace(0, 2 * math.pi, 33)]) * r
        seg = geometry.polyline_segments(ring, 0.03)
        self.scene.add_line_segments("/estimate/ring", seg, ESTIMATE_PATH_COLOR, thickness=0.02)
        self.scene.add_line_segments(
            "/estimate/heading",
            np.array([[[0.0, 0.0, 0.03], [r + 0.15, 0.0, 0.03]]]),
            ESTIMATE_PATH_COLOR,
            thickness=0.02,
        )
        if s.camera_position is not None and s.camera_look_at is not None:
            self.server.initial_camera.position = s.camera_position
            self.server.initial_camera.look_at = s.camera_look_at
            self._camera_framed = True  # the configured view is kept
        else:
            self.server.initial_camera.position = (-3.0, -7.0, 9.0)
            self.server.initial_camera.look_at = (3.0, 0.0, 0.0)

    def _build_gui(self) -> None:
        gui = self.gui
        gui.configure_theme(control_width="large", show_share_button=False)
        gui.add_markdown("**semnav dashboard**: the perception-action loop, live")
        tabs = gui.add_tab_group()
        with tabs.add_tab("Overview"):
            self.md_controller = _Text(gui.add_markdown(panels.controller_markdown(None, None, [])))
            self.md_objects = _Text(gui.add_markdown(panels.objects_markdown(None)))
            self.md_cbf = _Text(gui.add_markdown(panels.cbf_markdown(None, None, -1)))
            gui.add_html(panels.legend_html())
            self.md_events = _Text(gui.add_markdown(panels.events_markdown([])))
        with tabs.add_tab("Controls"):
            self._build_controls()
        with tabs.add_tab("Health"):
            self.md_health = _Text(gui.add_markdown("_no status yet_"))
            self.md_streams = _Text(gui.add_markdown(""))
        with tabs.add_tab("Camera"):
            self.md_camera = _Text(gui.add_markdown(f"**Camera**: {panels.NO_DATA}"))
            blank = np.full((48, 64, 3), 235, dtype=np.uint8)
            self.img_rgb = gui.add_image(blank, label="RGB", format="jpeg", visible=False)
            self.img_depth = gui.add_image(blank, label="depth", format="jpeg", visible=False)
        with tabs.add_tab("Plots"):
            s = self.settings
            self.img_consistency = gui.add_image(
                plots.render_plot(
                    {},
                    title="consistency E[v]",
                    ylabel="E[v]",
                    width=s.plot_width,
                    height=s.plot_height,
                ),
                label=None,
                format="png",
            )
            self.img_clearance = gui.add_image(
                plots.render_plot(
                    {},
                    title="clearance (truth)",
                    ylabel="m",
                    width=s.plot_width,
                    height=s.plot_height,
                ),
                label=None,
                format="png",
            )

    def _guard(self, where: str, fn: Callable[[], None]) -> None:
        try:
            fn()
        except Exception as exc:  # a bad input in a control must not kill the server
            self.actions.report_error(where, exc)

    def _build_controls(self) -> None:
        gui = self.gui
        with gui.add_folder("Goal"):
            self.md_goal = _Text(gui.add_markdown(f"goal: {panels.NO_DATA}"))
            self.cb_click_goal = gui.add_checkbox(
                "Click floor sets goal", True, hint="a click on the floor sends Goal/1 there"
            )
            self.num_goal_x = gui.add_number("goal x (m)", 6.0, step=0.1)
            self.num_goal_y = gui.add_number("goal y (m)", 0.0, step=0.1)
            self.btn_goal = gui.add_button("Send goal")
            self.btn_goal.on_click(lambda _e: self._guard("goal", self.send_typed_goal))

        with gui.add_folder("CBF (settings/cbf)"):
            self.dd_mode = gui.add_dropdown(
                "mode", CHOICES[("cbf", "mode")], initial_value="semantic"
            )
            self.dd_mode.on_update(
                lambda _e: self._guard(
                    "settings", lambda: self._send("cbf", "mode", self.dd_mode.value)
                )
            )
            self.sliders: dict[str, Any] = {}
            names = {"lambda_c": "λc", "lambda_s": "λs", "bias": "b (m)"}
            for key, r in CBF_RANGES.items():
                self.sliders[key] = self._slider(
                    "cbf", key, names[key], r.lo, r.hi, r.step, r.default
                )
        with gui.add_folder("Controller (settings/controller)"):
            self.dd_controller = gui.add_dropdown(
                "controller", CHOICES[("controller", "controller")], initial_value="cbf"
            )
            self.dd_controller.on_update(
                lambda _e: self._guard(
                    "settings",
                    lambda: self._send("controller", "controller", self.dd_controller.value),
                )
            )
            g = CONTROLLER_RANGES["gamma_bar"]
            self.sliders["gamma_bar"] = self._slider(
                "controller", "gamma_bar", "γ̄", g.lo, g.hi, g.step, g.default
            )
        with gui.add_folder("Simulation (sim/control)"):
            self.btn_pause = gui.add_button("Pause")
            self.btn_resume = gui.add_button("Resume")
            self.num_event = gui.add_number("event index (-1 = next)", -1, min=-1, step=1)
            self.btn_trigger = gui.add_button("Trigger scene change now")
            self.btn_pause.on_click(
                lambda _e: self._guard(
                    "sim", lambda: self.actions.send_sim_control(sim_control("pause"))
                )
            )
            self.btn_resume.on_click(
                lambda _e: self._guard(
                    "sim", lambda: self.actions.send_sim_control(sim_control("resume"))
                )
            )
            self.btn_trigger.on_click(lambda _e: self._guard("sim", self.trigger_event))

    def _slider(
        self, service: str, key: str, label: str, lo: float, hi: float, step: float, value: float
    ) -> Any:
        h = self.gui.add_slider(label, min=lo, max=hi, step=step, initial_value=value)
        h.on_update(
            lambda _e: self._guard("settings", lambda: self._send(service, key, float(h.value)))
        )
        return h

    def _send(self, service: str, key: str, value: float | str) -> None:
        self.actions.send_settings(settings_update(service, {key: value}))

    # -- control entry points (also called by tests) ---------------------------------
    def on_scene_click(self, ray_origin: Sequence[float], ray_direction: Sequence[float]) -> None:
        """A click in the scene: send a goal where the ray meets the floor."""
        if not self.cb_click_goal.value:
            return
        goal = goal_from_click(ray_origin, ray_direction, self.settings.goal_tolerance)
        if goal is not None:
            self.actions.send_goal(goal)

    def send_typed_goal(self) -> None:
        """Send the goal typed in the x, y fields."""
        self.actions.send_goal(
            goal_message(
                float(self.num_goal_x.value),
                float(self.num_goal_y.value),
                self.settings.goal_tolerance,
            )
        )

    def trigger_event(self) -> None:
        """Ask the simulator to start the event of the index field (-1: the next one)."""
        idx = int(self.num_event.value)
        self.actions.send_sim_control(sim_control("trigger_event", None if idx < 0 else idx))

    def enable_click(self) -> None:
        """Register the scene click callback (viser thread -> :meth:`on_scene_click`)."""

        @self.scene.on_click()
        def _(event: viser.SceneClickEvent) -> None:
            self._guard("click", lambda: self.on_scene_click(event.ray_origin, event.ray_direction))

    # -- rendering ------------------------------------------------------------------
    def _changed(self, state: DashboardState, stream: str, layer: str | None = None) -> bool:
        key = layer or stream
        v = state.versions.get(stream, 0)
        return v != 0 and self._drawn.get(key) != v

    def _mark(self, state: DashboardState, stream: str, layer: str | None = None) -> None:
        key = layer or stream
        self._drawn[key] = state.versions.get(stream, 0)
        self.renders[key] = self.renders.get(key, 0) + 1

    def render(
        self, state: DashboardState, now: float | None = None, now_wall: float | None = None
    ) -> None:
        """Update every layer whose stream changed (each at most at its own rate)."""
        t = time.monotonic() if now is None else now
        tw = time.time() if now_wall is None else now_wall
        for fn in (
            self._robot,
            self._paths,
            self._frustum,
            self._truth_objects,
            self._plan,
            self._global_path,
            self._goal,
        ):
            fn(state)
        if self._changed(state, "perception/observations", "cloud") and self._rates["cloud"].due(t):
            self._cloud(state)
        if self._changed(state, "mapper/objects", "library") and self._rates["library"].due(t):
            self._library(state)
        if self._changed(state, "cbf/grid", "heat") and self._rates["heat"].due(t):
            self._heat(state)
        if self._changed(state, "sim/frame", "image") and self._rates["image"].due(t):
            self._images(state)
        if self._rates["panel"].due(t):
            self._panels(state, t, tw)
        if self._rates["plot"].due(t):
            self._plots(state)

    def _pushed(self, layer: str, seq: int) -> None:
        if self.on_layer is not None:
            self.on_layer(layer, seq, time.time())

    def _robot(self, state: DashboardState) -> None:
        streams = ("sim/truth", "perception/pose", "sim/frame")
        key = sum(state.versions.get(s, 0) for s in streams)
        if self._drawn.get("robot") == key or key == 0:
            return
        pose = state.robot_pose()
        if pose is not None:
            x, y, th, _src = pose
            self.robot.position = (x, y, 0.0)
            self.robot.wxyz = geometry.yaw_quaternion(th)
            self.robot.visible = True
            if not self._camera_framed and _src == "truth":
                self._frame_camera(state)
        est = state.get("perception/pose", PoseEstimate)
        if est is not None:
            self.estimate.position = (est.x, est.y, 0.0)
            self.estimate.wxyz = geometry.yaw_quaternion(est.theta)
            self.estimate.visible = True
        self._drawn["robot"] = key
        self.renders["robot"] = self.renders.get("robot", 0) + 1

    def _frame_camera(self, state: DashboardState) -> None:
        """Centre the floor and the initial camera (new browser tabs) on the scene.

        On the robot, the goal and the objects other than walls (the room would make them
        small).
        """
        truth = state.get("sim/truth", GroundTruth)
        if truth is None:
            return
        pts = [(truth.robot.x, truth.robot.y)]
        for o in truth.objects:
            if o.class_name == "wall":
                continue
            r = 0.5 * math.hypot(o.size[0], o.size[1])
            pts += [(o.position[0] - r, o.position[1] - r), (o.position[0] + r, o.position[1] + r)]
        goal = state.get("goal", Goal)
        if goal is not None:
            pts.append((goal.x, goal.y))
        p = np.array(pts)
        lo, hi = p.min(axis=0), p.max(axis=0)
        c = 0.5 * (lo + hi)
        span = max(float((hi - lo).max()), 4.0)
        self.floor.position = (float(c[0]), float(c[1]), 0.0)
        self.server.initial_camera.look_at = (float(c[0]), float(c[1]), 0.0)
        self.server.initial_camera.position = (float(c[0]), float(c[1]) - 0.6 * span, 0.9 * span)
        self._camera_framed = True

    def _segments(
        self, name: str, seg: NDArray[np.float32], color: tuple[int, int, int], thickness: float
    ) -> None:
        if seg.shape[0] == 0:
            old = self._nodes.pop(name, None)
            if old is not None:
                old.remove()
            return
        self._nodes[name] = self.scene.add_line_segments(name, seg, color, thickness=thickness)

    def _points(
        self, name: str, pts: NDArray[np.float32], cols: NDArray[np.uint8], size: float
    ) -> None:
        if pts.shape[0] == 0:
            old = self._nodes.pop(name, None)
            if old is not None:
                old.remove()
            return
        self._nodes[name] = self.scene.add_point_cloud(
            name, pts, cols, point_size=size, point_shape="circle", point_shading="flat"
        )

    def _paths(self, state: DashboardState) -> None:
        for name, buf, color in (
            ("/paths/truth", state.truth_path, TRUTH_PATH_COLOR),
            ("/paths/estimate", state.estimate_path, ESTIMATE_PATH_COLOR),
            ("/paths/odometry", state.odometry_path, ODOMETRY_PATH_COLOR),
        ):
            if self._drawn.get(name) != buf.version:
                self._segments(name, buf.segments(Z_PATH), color, 0.025)
                self._drawn[name] = buf.version

    def _frustum(self, state: DashboardState) -> None:
        key = (
            state.versions.get("perception/observations", 0)
            + state.versions.get("sim/frame", 0)
            + state.versions.get("sim/truth", 0)
        )
        if self._drawn.get("frustum") == key or key == 0:
            return
        self._drawn["frustum"] = key
        obs = state.get("perception/observations", Observations)
        T: NDArray[np.float64] | None = None
        cam: CameraInfo | None = None
        if obs is not None:
            T, cam = obs.camera.T_world_camera, obs.camera
        else:
            frame = state.get("sim/frame", Frame)
            pose = state.robot_pose()
            if frame is not None and pose is not None:
                T = planar_matrix(pose[0], pose[1], pose[2]) @ frame.camera.T_base_camera
                cam = frame.camera
        if T is None or cam is None:
            return
        fov = geometry.vertical_fov(cam.height, cam.fy)
        self._nodes["/camera"] = self.scene.add_camera_frustum(
            "/camera",
            fov=fov,
            aspect=cam.width / cam.height,
            scale=0.35,
            color=(90, 90, 220),
            wxyz=geometry.matrix_to_quaternion(T[:3, :3]),
            position=tuple(T[:3, 3]),
        )

    def _truth_objects(self, state: DashboardState) -> None:
        if not self._changed(state, "sim/truth", "truth_boxes"):
            return
        truth = state.get("sim/truth", GroundTruth)
        self._drawn["truth_boxes"] = state.versions["sim/truth"]
        if truth is None:
            return
        key = tuple((o.name, *o.position, o.heading, *o.size) for o in truth.objects)
        if key == self._truth_boxes_key:
            return
        self._truth_boxes_key = key
        edges = [geometry.box_edges(o.position, o.heading, o.size) for o in truth.objects]
        seg = np.concatenate(edges) if edges else np.zeros((0, 2, 3), np.float32)
        self._segments("/truth/boxes", seg, (150, 150, 150), 0.01)
        self.renders["truth_boxes"] = self.renders.get("truth_boxes", 0) + 1

    def _plan(self, state: DashboardState) -> None:
        if not self._changed(state, "controller/plan"):
            return
        plan = state.get("controller/plan", Plan)
        self._mark(state, "controller/plan")
        if plan is None:
            return
        self._segments(
            "/plan", geometry.polyline_segments(plan.states[:, :2], Z_PLAN), PLAN_COLOR, 0.03
        )

    def _global_path(self, state: DashboardState) -> None:
        """The planner's path (purple); hidden while the planner has none."""
        if not self._changed(state, "planner/path"):
            return
        path = state.get("planner/path", Path)
        self._mark(state, "planner/path")
        way = np.zeros((0, 2)) if path is None or path.status != "ok" else path.waypoints
        self._segments(
            "/global_path", geometry.polyline_segments(way, Z_GLOBAL), GLOBAL_PATH_COLOR, 0.025
        )

    def _goal(self, state: DashboardState) -> None:
        if not self._changed(state, "goal"):
            return
        goal = state.get("goal", Goal)
        self._mark(state, "goal")
        if goal is None:
            return
        self._nodes["/goal"] = self.scene.add_cylinder(
            "/goal",
            radius=goal.tolerance,
            height=0.02,
            color=GOAL_COLOR,
            opacity=0.6,
            position=(goal.x, goal.y, 0.01),
            wxyz=(math.cos(math.pi / 4), math.sin(math.pi / 4), 0.0, 0.0),
        )
        self._nodes["/goal_label"] = self.scene.add_label(
            "/goal_label", f"goal ({goal.x:.2f}, {goal.y:.2f})", position=(goal.x, goal.y, 0.3)
        )
        self.md_goal.content = (
            f"goal on the bus: ({goal.x:.2f}, {goal.y:.2f}) m, "
            f"tolerance {goal.tolerance:.2f} m (from {goal.source or '?'})"
        )

    def _cloud(self, state: DashboardState) -> None:
        obs = state.get("perception/observations", Observations)
        self._mark(state, "perception/observations", "cloud")
        if obs is None:
            return
        segs = [s for s in obs.segments if s.points.shape[0] > 0]
        if not segs:
            self._points(
                "/observations", np.zeros((0, 3), np.float32), np.zeros((0, 3), np.uint8), 0.03
            )
            return
        pts = np.concatenate([s.points for s in segs])
        cols = colors.class_colors([s.class_name for s in segs], [s.points.shape[0] for s in segs])
        idx = surface.subsample_indices(pts.shape[0], self.settings.max_cloud_points)
        self._points("/observations", pts[idx], cols[idx], 0.03)
        self._pushed("cloud", obs.seq)

    def _library(self, state: DashboardState) -> None:
        lib = state.get("mapper/objects", ObjectLibrary)
        self._mark(state, "mapper/objects", "library")
        if lib is None:
            return
        all_pts: list[NDArray[np.float32]] = []
        all_cols: list[NDArray[np.uint8]] = []
        for label in self._labels:
            label.remove()
        self._labels = []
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
            self._labels.append(
                self.scene.add_label(
                    f"/objects/labels/{o.id}",
                    f"#{o.id} {o.class_name} E[v]={o.consistency:.2f}",
                    position=(o.position[0], o.position[1], top + 0.15),
                )
            )
        pts = np.concatenate(all_pts) if all_pts else np.zeros((0, 3), np.float32)
        cols = np.concatenate(all_cols) if all_cols else np.zeros((0, 3), np.uint8)
        idx = surface.subsample_indices(pts.shape[0], self.settings.max_surface_points)
        self._points("/objects/surface", pts[idx], cols[idx], 0.04)
        self.md_objects.content = panels.objects_markdown(lib)
        self._pushed("library", lib.seq)

    def _heat(self, state: DashboardState) -> None:
        grid = state.get("cbf/grid", CbfGrid)
        self._mark(state, "cbf/grid", "heat")
        if grid is None:
            return
        p = grid.params
        ny, nx = grid.h.shape
        res = grid.resolution
        origin = (grid.origin[0], grid.origin[1])
        img = colors.h_heatmap(
            grid.h, p.cutoff, max(p.bias * p.lambda_s, p.bias), self.settings.heatmap_alpha
        )
        cx = origin[0] + 0.5 * (nx - 1) * res
        cy = origin[1] + 0.5 * (ny - 1) * res
        self._nodes["/cbf/heat"] = self.scene.add_image(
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
        self._segments(
            "/cbf/zero", contours.segments_3d(zero, Z_CONTOUR), colors.ZERO_CONTOUR_COLOR, 0.04
        )
        self._segments(
            "/cbf/cutoff", contours.segments_3d(cut, Z_CONTOUR), colors.CUTOFF_CONTOUR_COLOR, 0.03
        )
        mask = grid.h < p.cutoff - colors.cutoff_tolerance(p.cutoff)
        bounds = contours.region_boundaries(grid.object_id, mask, origin, res)
        self._segments(
            "/cbf/regions", contours.segments_3d(bounds, Z_CONTOUR), (120, 120, 120), 0.01
        )
        for label in self._region_labels:
            label.remove()
        self._region_labels = [
            self.scene.add_label(
                f"/cbf/labels/{r.object_id}",
                f"region #{r.object_id}",
                position=(r.x, r.y, 0.05),
                font_screen_scale=0.8,
            )
            for r in contours.region_labels(grid.object_id, grid.h, p.cutoff, origin, res)
        ]
        self.md_cbf.content = panels.cbf_markdown(
            p.model_dump(), grid.mode, grid.library_seq, grid.degraded, grid.library_stamp
        )
        self._pushed("heat", grid.seq)

    def _images(self, state: DashboardState) -> None:
        frame = state.get("sim/frame", Frame)
        self._mark(state, "sim/frame", "image")
        if frame is None:
            return
        self.img_rgb.image = frame.rgb
        self.img_depth.image = colors.colorize_depth(frame.depth, self.settings.depth_max)
        self.img_rgb.visible = True
        self.img_depth.visible = True
        self.md_camera.content = (
            f"**Camera** frame {frame.frame_seq}, t = {frame.stamp:.1f} s, "
            f"{frame.camera.width}x{frame.camera.height}, {len(frame.instances)} instances"
        )

    def _panels(self, state: DashboardState, now: float, now_wall: float) -> None:
        cmd = state.get("controller/cmd_vel", VelocityCommand)
        plan = state.get("controller/plan", Plan)
        self.md_controller.content = panels.controller_markdown(
            cmd, plan, state.solve_ms, state.command_status, state.get("planner/path", Path)
        )
        if state.versions.get("mapper/objects", 0) == 0:
            self.md_objects.content = panels.objects_markdown(None)
        self.md_events.content = panels.events_markdown(state.events)
        self.md_health.content = "**Service health**\n\n" + health_markdown(state.health.rows(now))
        self.md_streams.content = "**Streams**\n\n" + panels.streams_markdown(
            state.latest, state.versions, [*STATE_STREAMS, EVENT_STREAM, STATUS_STREAM], now_wall
        )
        self.renders["panels"] = self.renders.get("panels", 0) + 1

    def _plots(self, state: DashboardState) -> None:
        key = (state.consistency.version, state.clearance.version)
        if self._drawn.get("plots") == hash(key):
            return
        self._drawn["plots"] = hash(key)
        s = self.settings
        series = {k: state.consistency.series(k) for k in state.consistency.labels()}
        self.img_consistency.image = plots.render_plot(
            series,
            title="consistency E[v] per object",
            ylabel="E[v]",
            width=s.plot_width,
            height=s.plot_height,
            ylim=(0.0, 1.02),
        )
        self.img_clearance.image = plots.render_plot(
            {"clearance": state.clearance.series("clearance")},
            title="clearance (truth)",
            ylabel="m",
            width=s.plot_width,
            height=s.plot_height,
            colors={"clearance": (0, 0, 0)},
            hlines={"contact": 0.0},
        )
        self.renders["plots"] = self.renders.get("plots", 0) + 1
