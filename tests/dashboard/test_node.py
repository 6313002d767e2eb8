"""The dashboard node on a fake bus: every stream reaches the state model and the scene,
and the controls publish Goal/1, SettingsUpdate/1 and SimControl/1."""

from __future__ import annotations

import threading
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from schemas.keys import GOAL
from schemas.messages import Goal, GroundTruth, ObservationCamera, Observations, TruthObject
from services.bus import FakeBus
from services.dashboard.config import DashboardSettings
from services.dashboard.geometry import matrix_to_quaternion, vertical_fov
from services.foundation.scenario import SCENARIO_DIR, load_scenario
from tests.dashboard.fixtures import messages
from tests.dashboard.harness import Harness, edit
from tests.util import wait_for


@pytest.fixture
def h() -> Iterator[Harness]:
    harness = Harness()
    yield harness
    harness.close()


def test_before_any_data_the_panels_say_no_data_yet(h: Harness) -> None:
    h.node.step(now=0.0)
    v = h.node.view
    assert "no data yet" in v.library.table.content
    assert "no data yet" in v.panels.controller.content
    assert "| `cbf/grid` | 0 | | | _no data yet_ |" in v.panels.streams.content
    assert "cbf/grid" not in h.node.state.latest
    assert not v.robot.robot.visible


def test_one_message_of_every_stream_updates_state_and_scene(h: Harness) -> None:
    sent = {k: h.publish_stream(k, m) for k, m in messages().items()}
    h.node.step(now=10.0)
    st = h.node.state
    for suffix in (
        "sim/frame",
        "sim/truth",
        "perception/observations",
        "perception/pose",
        "mapper/objects",
        "cbf/grid",
        "controller/cmd_vel",
        "controller/plan",
        "planner/path",
        "goal",
    ):
        assert st.versions[suffix] == 1, suffix
        assert st.latest[suffix].seq == sent[suffix].seq and st.latest[suffix].source == "simulator"
    assert [e.kind for e in st.events] == ["object_move_started"]
    rows = {r.service: r for r in st.health.rows(10.0)}
    assert rows["simulator"].alive and rows["simulator"].rejected == 2
    assert rows["perception"].state == "down"
    assert len(st.truth_path) == 1 and len(st.estimate_path) == 1
    assert st.consistency.labels() == ["#0 drawer_wheeled", "#1 drawer_static"]
    v = h.node.view
    for layer in (
        "robot",
        "cloud",
        "library",
        "heat",
        "image",
        "controller/plan",
        "planner/path",
        "goal",
        "panels",
        "plots",
        "truth_boxes",
    ):
        assert v.renders.get(layer) == 1, layer
    assert v.robot.robot.visible and tuple(v.robot.robot.position) == pytest.approx((1.0, 0.2, 0.0))
    assert "drawer_wheeled" in v.library.table.content and "0.60" in v.library.table.content
    assert "status **ok**" in v.panels.controller.content
    assert "global path **ok**: 5.20 m, 3 waypoints" in v.panels.controller.content
    assert v.path.line.handle is not None
    assert "semantic" in v.grid.panel.content
    assert [lbl.text for lbl in v.grid.region_labels] == ["region #0", "region #1"]
    # nothing new: the next frame rebuilds no heavy layer
    h.node.step(now=20.0)
    assert v.renders["heat"] == v.renders["library"] == v.renders["cloud"] == 1
    # a new grid is redrawn, a second one within the heat-map period waits for the next
    h.publish_stream("cbf/grid", messages()["cbf/grid"])
    h.node.step(now=20.1)
    h.publish_stream("cbf/grid", messages()["cbf/grid"])
    h.node.step(now=20.2)
    assert v.renders["heat"] == 2
    h.node.step(now=21.0)
    assert v.renders["heat"] == 3 and st.versions["cbf/grid"] == 3


def test_the_frustum_follows_perceptions_camera_and_is_moved_not_re_added(h: Harness) -> None:
    obs = messages()["perception/observations"]
    assert isinstance(obs, Observations)
    h.publish_stream("perception/observations", obs)
    h.node.step(now=10.0)
    layer = h.node.view.frustum
    first = layer.frustum
    assert layer.renders == 1 and first is not None
    T = obs.camera.T_world_camera
    assert tuple(first.position) == pytest.approx(tuple(T[:3, 3]))
    assert tuple(first.wxyz) == pytest.approx(matrix_to_quaternion(T[:3, :3]))
    fov = vertical_fov(obs.camera.height, obs.camera.fy)
    assert first.fov == pytest.approx(fov)
    # the camera turned 90 deg about the world z, moved 1 m along x, zoomed in 2x
    turn = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    moved = T.copy()
    moved[:3, :3] = turn @ T[:3, :3]
    moved[0, 3] += 1.0
    cam = ObservationCamera.model_validate(
        {**obs.camera.model_dump(), "T_world_camera": moved, "fy": 2.0 * obs.camera.fy}
    )
    h.publish_stream("perception/observations", obs.model_copy(update={"camera": cam}))
    h.node.step(now=11.0)
    assert layer.renders == 2 and layer.frustum is first
    assert tuple(first.position) == pytest.approx(tuple(moved[:3, 3]))
    assert tuple(first.wxyz) == pytest.approx(matrix_to_quaternion(moved[:3, :3]))
    assert first.fov == pytest.approx(vertical_fov(obs.camera.height, 2.0 * obs.camera.fy))
    assert first.fov < fov
    h.node.step(now=12.0)  # nothing new: not drawn again
    assert layer.renders == 2


def test_click_and_typed_goal_publish_goal(h: Harness) -> None:
    v = h.node.view
    v.on_scene_click((0.0, -5.0, 5.0), (0.5, 0.5, -0.5))
    g = h.goals.take()
    assert g is not None and (g.x, g.y) == pytest.approx((5.0, 0.0))
    assert g.tolerance == h.node.settings.goal_tolerance and g.source == "dashboard"
    v.on_scene_click((0.0, 0.0, 5.0), (1.0, 0.0, 0.2))  # at the sky: no goal
    assert h.goals.take() is None
    edit(v.controls.num_goal_x, 1.5)
    edit(v.controls.num_goal_y, -0.75)
    edit(v.controls.btn_goal, True)  # a click on "Send goal"
    g2 = h.goals.take()
    assert g2 is not None and (g2.x, g2.y) == (1.5, -0.75) and g2.seq == g.seq + 1
    # the dashboard hears its own goal and draws it
    h.node.step(now=1.0)
    assert h.node.state.get("goal", Goal) == g2
    assert "(1.50, -0.75)" in v.controls.md_goal.content
    edit(v.controls.cb_click_goal, False)
    v.on_scene_click((0.0, -5.0, 5.0), (0.5, 0.5, -0.5))
    assert h.goals.take() is None


def test_sliders_and_buttons_publish_settings_and_sim_control(h: Harness) -> None:
    v = h.node.view
    edit(v.controls.sliders["lambda_c"], 2.5)
    edit(v.controls.dd_mode, "geometric")
    edit(v.controls.sliders["gamma_bar"], 0.03)
    edit(v.controls.dd_controller, "state")
    cbf = h.cbf.drain()
    ctl = h.ctl.drain()
    assert [(u.service, u.values) for u in cbf] == [
        ("cbf", {"lambda_c": 2.5}),
        ("cbf", {"mode": "geometric"}),
    ]
    assert [(u.service, u.values) for u in ctl] == [
        ("controller", {"gamma_bar": 0.03}),
        ("controller", {"controller": "state"}),
    ]
    edit(v.controls.btn_pause, True)
    edit(v.controls.btn_resume, True)
    edit(v.controls.btn_trigger, True)
    edit(v.controls.num_event, 1)
    edit(v.controls.btn_trigger, True)
    assert [(c.action, c.event) for c in h.sim.drain()] == [
        ("pause", None),
        ("resume", None),
        ("trigger_event", None),
        ("trigger_event", 1),
    ]
    assert h.bus.status.get("settings_sent") == 4 and h.bus.status.get("sim_controls_sent") == 4


def test_run_loop_renders_until_stopped(h: Harness) -> None:
    stop = threading.Event()
    t = threading.Thread(target=h.node.run, args=(stop,), daemon=True)
    t.start()
    try:
        for k, m in messages().items():
            h.publish_stream(k, m)
        wait_for(lambda: h.node.view.renders.get("heat"), 10.0, "heat map drawn by the loop")
        wait_for(lambda: h.bus.status.rate_hz() > 0, 10.0, "render ticks")
    finally:
        stop.set()
        t.join(10.0)
    assert not t.is_alive()
    assert h.bus.status.get("errors") == 0, h.bus.status.last_error


def test_layer_hook_reports_the_seq_of_each_pushed_layer(h: Harness) -> None:
    pushed: list[tuple[str, int, float]] = []
    h.node.view.on_layer = lambda layer, seq, t: pushed.append((layer, seq, t))
    sent = {k: h.publish_stream(k, m) for k, m in messages().items()}
    h.node.step(now=10.0)
    seqs = {layer: seq for layer, seq, _t in pushed}
    assert seqs == {
        "heat": sent["cbf/grid"].seq,
        "library": sent["mapper/objects"].seq,
        "cloud": sent["perception/observations"].seq,
    }
    assert all(t >= sent["cbf/grid"].wall_time for _l, _s, t in pushed)
    h.node.step(now=20.0)  # nothing new: nothing pushed
    assert len(pushed) == 3


def test_configured_camera_is_kept_and_walls_do_not_frame_the_view() -> None:
    cam = {"camera_position": (1.0, -3.0, 3.0), "camera_look_at": (3.0, 0.0, 0.0)}
    fixed = Harness(**cam)
    auto = Harness()
    try:
        msgs = messages()
        truth = msgs["sim/truth"]
        assert isinstance(truth, GroundTruth)
        wall = TruthObject(
            instance_id=9,
            name="wall_far",
            class_name="wall",
            position=[40.0, 0.0, 0.5],
            heading=0.0,
            size=[0.1, 6.0, 1.0],
        )
        msgs["sim/truth"] = truth.model_copy(update={"objects": [*truth.objects, wall]})
        for harness in (fixed, auto):
            for k, m in msgs.items():
                harness.publish_stream(k, m)
            harness.node.step(now=10.0)
        c = fixed.node.server.initial_camera
        assert tuple(c.position) == pytest.approx(cam["camera_position"])
        assert tuple(c.look_at) == pytest.approx(cam["camera_look_at"])
        # robot at x = 1, drawers at x = 3, goal at x = 6: the middle, not toward x = 40
        look = auto.node.server.initial_camera.look_at
        assert 2.5 < look[0] < 4.5
    finally:
        fixed.close()
        auto.close()
    with pytest.raises(ValueError, match="camera_position, camera_look_at"):
        DashboardSettings(camera_position=(0.0, 0.0, 1.0))


def test_the_dashboards_goal_is_sent_once_and_latched(h: Harness) -> None:
    """No periodic re-send: the goal key is latched, so a controller that (re)starts later
    gets the dashboard's goal from the bus."""
    h.node.view.on_scene_click((0.0, -5.0, 5.0), (0.5, 0.5, -0.5))
    first = h.goals.take()
    assert first is not None
    for k in range(1, 30):
        h.node.step(now=100.0 + k)
    assert h.goals.take() is None and h.bus.status.get("goals_sent") == 1
    restarted = FakeBus("controller", h.hub).latest(GOAL).take()
    assert restarted is not None and (restarted.x, restarted.y) == (first.x, first.y)
    assert restarted.source == "dashboard"


def test_a_taken_port_is_refused_with_its_number_and_the_option_to_change() -> None:
    """viser would silently move to the next port; the dashboard refuses to start."""
    import socket

    from services.bus import FakeBus, FakeHub
    from services.dashboard.node import DashboardNode, PortTakenError, run
    from tests.util import free_port

    with socket.socket() as taken:
        taken.bind(("127.0.0.1", free_port()))
        taken.listen()
        port = int(taken.getsockname()[1])
        settings = DashboardSettings(port=port)
        bus = FakeBus("dashboard", FakeHub())
        try:
            with pytest.raises(PortTakenError) as err:
                DashboardNode(bus, settings)
            assert f"port {port} on 127.0.0.1 is taken" in str(err.value)
            assert "--set dashboard.port=N" in str(err.value)
            # the service's entry point exits with status 2 instead of a traceback
            with pytest.raises(SystemExit) as ex:
                run(bus, settings, threading.Event())
            assert ex.value.code == 2
        finally:
            bus.close()


def test_load_scenario_resets_the_stack_and_the_new_dashboard_sends_its_goal(
    h: Harness, tmp_path: Path
) -> None:
    text = (SCENARIO_DIR / "narrow_gap.toml").read_text()
    own = tmp_path / "mine.toml"
    own.write_text(
        text.replace(
            "position = [6.0, 0.0]\ntolerance = 0.2", "position = [5.5, 0.4]\ntolerance = 0.3", 1
        )
    )
    v = h.node.view
    edit(v.controls.txt_scenario, str(own))
    edit(v.controls.num_seed, 3)
    edit(v.controls.btn_load, True)
    (reset,) = h.resets.drain()
    assert reset.run_id.startswith("dashboard-") and not reset.from_defaults
    assert reset.settings == {
        "simulator": {"scenario": str(own.resolve()), "seed": 3},
        "dashboard": {"scenario": str(own.resolve())},
    }
    assert h.bus.status.get("resets_sent") == 1
    # the path field empty: the dropdown's shipped scenario
    edit(v.controls.txt_scenario, "")
    edit(v.controls.dd_scenario, "corridor")
    edit(v.controls.num_seed, 0)
    edit(v.controls.btn_load, True)
    (shipped,) = h.resets.drain()
    assert shipped.settings["simulator"] == {
        "scenario": str((SCENARIO_DIR / "corridor.toml").resolve()),
        "seed": 0,
    }
    # a scenario that does not load is refused in the dashboard, nothing is sent
    bad = tmp_path / "bad.toml"
    bad.write_text(text.replace("[goal]", "[goal]\nbogus = 1", 1))
    edit(v.controls.txt_scenario, str(bad))
    edit(v.controls.btn_load, True)
    edit(v.controls.txt_scenario, str(tmp_path / "missing.toml"))
    edit(v.controls.btn_load, True)
    assert h.resets.drain() == [] and h.bus.status.get("resets_sent") == 2
    assert h.bus.status.get("errors") == 2
    # the dashboard the reset starts publishes the scenario's goal (latched)
    after = Harness(scenario=str(own))
    try:
        after.node.send_scenario_goal()
        goal = after.goals.take()
        scenario = load_scenario(own)
        assert scenario.goal.position[:2] == (5.5, 0.4) or list(scenario.goal.position[:2]) == [
            5.5,
            0.4,
        ]
        assert goal is not None and (goal.x, goal.y, goal.tolerance) == (5.5, 0.4, 0.3)
    finally:
        after.close()
