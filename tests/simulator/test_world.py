"""The simulated world: determinism, depth, masks, collisions, events, odometry."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest

from services.foundation.scenario import Scenario, load_scenario, parse_scenario
from services.simulator.config import CameraSettings, OdometrySettings, SimulatorSettings
from services.simulator.errors import SimulatorError
from services.simulator.world import SimWorld

SMALL = CameraSettings(width=160, height=120)


def _settings(**kw: Any) -> SimulatorSettings:
    kw.setdefault("camera", SMALL)
    return SimulatorSettings(**kw)


def _scene(objects: list[dict[str, Any]], **kw: Any) -> Scenario:
    data: dict[str, Any] = {
        "name": "test",
        "robot": {"start": [0.0, 0.0, 0.0], "radius": 0.25},
        "goal": {"position": [50.0, 50.0]},
        "objects": objects,
        **kw,
    }
    return parse_scenario(data)


def _wall_ahead(face_x: float, height: float = 1.0) -> dict[str, Any]:
    """A 20 m wide wall whose face toward the robot is at x = face_x."""
    return {
        "name": "wall",
        "class": "wall",
        "size": [0.2, 20.0, height],
        "position": [face_x + 0.1, 0.0],
    }


# --- determinism ------------------------------------------------------------------------


def _fit_fx_cx(depth: np.ndarray, th: float) -> tuple[float, float]:
    """fx and cx (px) fitted to the middle image row of the wall whose face is at x = 3
    (``_wall_ahead(3.0)``) seen by the robot at the origin turned by ``th`` rad: the
    camera, 0.2 m ahead of the base, sees 1/Z = (cos th + sin th (u - cx) / fx) / D with
    D = 3 - 0.2 cos th, linear in the column u."""
    D = 3.0 - 0.2 * math.cos(th)
    u = np.arange(depth.shape[1])
    slope, icpt = np.polyfit(u, 1.0 / depth[depth.shape[0] // 2].astype(np.float64), 1)
    fx = math.sin(th) / (slope * D)
    cx = (math.cos(th) - icpt * D) * fx / math.sin(th)
    return fx, cx


def _run(seed: int, commands: np.ndarray) -> tuple[list[Any], list[Any], list[np.ndarray]]:
    truths, odoms, depths = [], [], []
    with SimWorld(load_scenario("scene_change"), _settings(seed=seed)) as world:
        for k, cmd in enumerate(commands):
            world.step((float(cmd[0]), float(cmd[1]), float(cmd[2])))
            truths.append(world.truth())
            odoms.append(world.odometry())
            if k % 10 == 0:
                depths.append(world.render().depth)
    return truths, odoms, depths


def test_lockstep_determinism_same_seed_same_commands() -> None:
    rng = np.random.default_rng(7)
    commands = rng.uniform([-0.2, -0.6, -1.0], [0.8, 0.6, 1.0], size=(60, 3))
    a = _run(3, commands)
    b = _run(3, commands)
    c = _run(4, commands)
    assert a[0] == b[0]  # identical truth: poses, objects (incl. the pushed drawer), contacts
    assert a[1] == b[1]  # identical odometry
    for da, db in zip(a[2], b[2], strict=True):
        np.testing.assert_array_equal(da, db)  # identical depth noise
    # the seed drives the noise only: the truth is the same, odometry and depth are not
    assert a[0] == c[0]
    assert a[1] != c[1]
    assert not np.array_equal(a[2][1], c[2][1])
    # the run is not trivial: the robot moved, and the drawer was pushed
    assert a[0][-1].robot != a[0][0].robot
    assert a[0][-1].objects[0].position[1] == 0.75


def test_two_worlds_in_one_process_do_not_interfere() -> None:
    near = _scene([_wall_ahead(1.2)])
    far = _scene([_wall_ahead(4.2)])
    settings = _settings(depth_noise_sigma=0.0)
    with SimWorld(near, settings) as w_near, SimWorld(far, settings) as w_far:
        d_near = w_near.render().depth
        d_far = w_far.render().depth
    cy, cx = 60, 80
    assert d_near[cy, cx] == pytest.approx(1.0, abs=1e-3)
    assert d_far[cy, cx] == pytest.approx(4.0, abs=1e-3)


# --- depth ------------------------------------------------------------------------------


def test_depth_on_a_flat_wall_is_linear_and_exact_without_noise() -> None:
    face_x = 3.2  # camera 0.2 m ahead of the base centre -> 3.0 m to the wall
    settings = _settings(depth_noise_sigma=0.0)
    with SimWorld(_scene([_wall_ahead(face_x)]), settings) as world:
        frame = world.render()
    wall = frame.instance == 0
    assert wall.sum() > 0.3 * wall.size
    # a fronto-parallel plane has the same z-depth in every pixel
    assert np.abs(frame.depth[wall] - 3.0).max() < 1e-3
    # floor: z = h fy / (v - cy) at image row v (camera 0.4 m above the floor, no pitch)
    K = frame.intrinsics
    v = K.height - 1  # the bottom row sees the floor 0.79 m ahead
    assert frame.instance[v, K.width // 2] == -1
    assert frame.depth[v, K.width // 2] == pytest.approx(0.4 * K.fy / (v - K.cy), rel=2e-3)
    # above the 1 m wall there is no return: depth 0, and finite everywhere
    assert np.all(frame.depth[0] == 0.0)
    assert np.isfinite(frame.depth).all()
    assert frame.depth.dtype == np.float32 and frame.depth.shape == (120, 160)


def test_depth_noise_has_the_configured_sigma() -> None:
    sigma = 0.02
    settings = _settings(depth_noise_sigma=sigma, seed=11)
    with SimWorld(_scene([_wall_ahead(2.7)]), settings) as world:
        frame = world.render()
    wall = frame.depth[frame.instance == 0].astype(np.float64)
    assert wall.size > 5000
    assert abs(wall.mean() - 2.5) < 0.002
    assert abs(wall.std() - sigma) < 0.05 * sigma
    # no noise where there is no return
    assert np.all(frame.depth[0] == 0.0)
    assert np.isfinite(frame.depth).all() and frame.depth.min() >= 0.0


# --- masks and intrinsics ---------------------------------------------------------------


def test_instance_mask_labels_the_box_and_not_the_floor() -> None:
    drawer = {
        "name": "drawer",
        "class": "drawer_wheeled",
        "size": [0.5, 0.6, 0.75],
        "position": [2.45, 0.3],
    }
    settings = _settings(depth_noise_sigma=0.0)
    scene = _scene([_wall_ahead(5.0), drawer])
    with SimWorld(scene, settings) as world:
        frame = world.render()
    K = frame.intrinsics
    assert frame.instance.dtype == np.int32
    assert [(i.instance_id, i.class_name) for i in frame.instances] == [
        (0, "wall"),
        (1, "drawer_wheeled"),
    ]
    # front face of the drawer: x = 2.2 (2.0 m from the camera), y in [0.0, 0.6], z in [0, 0.75]
    z = 2.0
    u_left = K.cx - K.fx * 0.6 / z  # world y = +0.6 is image-left (camera x = -y)
    u_right = K.cx - K.fx * 0.0 / z
    v_top = K.cy - K.fy * (0.75 - 0.4) / z
    cols = np.flatnonzero((frame.instance == 1).any(axis=0))
    rows = np.flatnonzero((frame.instance == 1).any(axis=1))
    assert cols[0] == pytest.approx(u_left, abs=1.0)
    assert cols[-1] == pytest.approx(u_right, abs=1.0)
    assert rows[0] == pytest.approx(v_top, abs=1.0)
    u_mid, v_mid = round((u_left + u_right) / 2), round(K.cy)
    assert frame.instance[v_mid, u_mid] == 1
    assert frame.depth[v_mid, u_mid] == pytest.approx(2.0, abs=1e-3)
    assert frame.instance[K.height - 1, K.width // 2] == -1  # the floor is not an object
    assert frame.rgb.dtype == np.uint8 and frame.rgb.shape == (120, 160, 3)
    # the drawer's class colour is red-dominant, the wall grey
    r, g, b = frame.rgb[v_mid, u_mid].astype(int)
    assert r > g + 60 and r > b + 60


def test_camera_extrinsics_follow_opencv_convention() -> None:
    scene = _scene([_wall_ahead(5.0)], robot={"start": [1.0, 2.0, math.pi / 2], "radius": 0.25})
    with SimWorld(scene, _settings()) as world:
        frame = world.render()
        T_bc = frame.T_base_camera
        assert T_bc.dtype == np.float64 and T_bc.shape == (4, 4)
        np.testing.assert_allclose(T_bc[:3, 2], [1.0, 0.0, 0.0])  # optical axis = base x
        np.testing.assert_allclose(T_bc[:3, 0], [0.0, -1.0, 0.0])  # image right = base -y
        np.testing.assert_allclose(T_bc[:3, 1], [0.0, 0.0, -1.0])  # image down = base -z
        np.testing.assert_allclose(T_bc[:3, 3], [0.2, 0.0, 0.4])
        # facing +y in the world: the camera looks along world +y from (1.0, 2.2, 0.4)
        np.testing.assert_allclose(frame.T_world_camera[:3, 2], [0.0, 1.0, 0.0], atol=1e-12)
        np.testing.assert_allclose(frame.T_world_camera[:3, 3], [1.0, 2.2, 0.4], atol=1e-12)
    K = frame.intrinsics
    assert (K.width, K.height, K.cx, K.cy) == (160, 120, 80.0, 59.0)
    assert K.fx == K.fy == pytest.approx(80.0 / math.tan(math.radians(34.5)))


def test_published_intrinsics_match_the_rendered_rays() -> None:
    """Fit fx, cx on a wall seen at a yaw and fy, cy on the floor; compare with the model."""
    th = 0.3  # rad: the robot is turned left of the wall's normal
    scene = _scene([_wall_ahead(3.0, height=3.0)], robot={"start": [0.0, 0.0, th]})
    with SimWorld(scene, _settings(depth_noise_sigma=0.0)) as world:
        frame = world.render()
        K = frame.intrinsics
        fx, cx = _fit_fx_cx(frame.depth, th)
        assert fx == pytest.approx(K.fx, rel=1e-4)
        assert cx == pytest.approx(K.cx, abs=0.01)
    scene = _scene([_wall_ahead(9.0, height=0.05)])
    with SimWorld(scene, _settings(depth_noise_sigma=0.0)) as world:
        frame = world.render()
        # floor 0.4 m below the camera: 1/Z = (v - cy) / (0.4 fy)
        v = np.arange(K.height // 2 + 4, K.height)
        slope, icpt = np.polyfit(v, 1.0 / frame.depth[v, K.width // 2].astype(np.float64), 1)
        assert 1.0 / (0.4 * slope) == pytest.approx(K.fy, rel=2e-3)
        assert -icpt / slope == pytest.approx(K.cy, abs=0.05)


# --- collisions and clearance -----------------------------------------------------------


def test_driving_into_a_wall_is_one_collision_and_the_robot_stops_at_contact() -> None:
    with SimWorld(_scene([_wall_ahead(2.0)]), _settings()) as world:
        records = []
        for _ in range(30):  # 0.5 m/s for 6 s: would reach x = 3.0
            records += world.step((0.5, 0.0, 0.0))
            assert world.truth().robot.x <= 1.75
        truth = world.truth()
        assert truth.robot.x == pytest.approx(1.75, abs=1e-9)
        assert truth.collisions == 1
        assert truth.in_collision
        assert -1e-9 <= truth.clearance <= 1e-9
        assert [(r.kind, r.object_name) for r in records] == [("collision", "wall")]
        assert records[0].time == pytest.approx(3.6)  # 1.75 m at 0.1 m per step: step 18
        # sliding along the wall keeps the contact (no new collision)
        world.step((0.0, 0.5, 0.0))
        assert world.truth().robot.y == pytest.approx(0.1)
        assert world.truth().collisions == 1
        # backing off ends the contact; driving in again is a second collision
        world.step((-0.5, 0.0, 0.0))
        assert not world.truth().in_collision
        assert world.truth().clearance == pytest.approx(0.1, abs=1e-9)
        world.step((0.5, 0.0, 0.0))
        world.step((0.5, 0.0, 0.0))
        assert world.truth().collisions == 2


def test_fast_command_cannot_tunnel_through_a_thin_wall() -> None:
    thin = {"name": "thin", "class": "wall", "size": [0.02, 5.0, 1.0], "position": [0.6, 0.0]}
    settings = _settings(limits={"vx_max": 5.0})
    with SimWorld(_scene([thin]), settings) as world:
        world.step((5.0, 0.0, 0.0), dt=0.5)  # 2.5 m in one step, across the wall
        assert world.truth().robot.x == pytest.approx(0.59 - 0.25, abs=1e-9)
        assert world.truth().collisions == 1


def test_clearance_is_exact_for_a_rotated_box() -> None:
    heading = math.radians(30.0)
    c, s = math.cos(heading), math.sin(heading)
    box = {
        "name": "cart",
        "class": "cart",
        "size": [1.0, 0.6, 0.8],
        "position": [2.0, 1.0],
        "heading": heading,
    }
    # the robot beyond the box's (-x, -y) corner by (0.3, 0.4) in the box's frame
    lx, ly = -0.5 - 0.3, -0.3 - 0.4
    start = [2.0 + c * lx - s * ly, 1.0 + s * lx + c * ly, 0.0]
    scene = _scene([box], robot={"start": start, "radius": 0.25})
    with SimWorld(scene, _settings()) as world:
        truth = world.truth()
        assert truth.clearance == pytest.approx(0.5 - 0.25, abs=1e-12)
        assert truth.nearest_object == 0
        assert truth.objects[0].position == (2.0, 1.0, 0.4)
        assert truth.objects[0].heading == pytest.approx(heading)
        assert truth.objects[0].stationarity == 0
        # beside the +x face, 0.1 m from the surface to the disk
        fx, fy = 2.0 + c * (0.5 + 0.35), 1.0 + s * (0.5 + 0.35)
        assert world.clearance_at(fx, fy) == pytest.approx(0.1, abs=1e-12)


def test_object_pushed_into_the_robot_is_a_collision_and_the_robot_can_leave() -> None:
    box = {"name": "cart", "class": "cart", "size": [0.4, 0.4, 0.8], "position": [1.0, 0.0]}
    event = {"time": 0.0, "object": "cart", "move_to": [0.4, 0.0], "duration": 0.0}
    with SimWorld(_scene([box], events=[event]), _settings()) as world:
        records = world.step((0.0, 0.0, 0.0))
        assert [r.kind for r in records] == ["object_move_started", "object_moved", "collision"]
        truth = world.truth()
        assert truth.clearance == pytest.approx(-0.05)
        assert truth.in_collision and truth.collisions == 1
        world.step((0.5, 0.0, 0.0))  # deeper: refused
        assert world.truth().robot.x == 0.0
        world.step((-0.5, 0.0, 0.0))  # away: allowed
        assert world.truth().robot.x == pytest.approx(-0.1)
        assert world.truth().clearance == pytest.approx(0.05)
        assert not world.truth().in_collision


# --- events and the end of a scenario ---------------------------------------------------


def test_scripted_event_moves_the_object_to_move_to_at_time_plus_duration() -> None:
    scenario = load_scenario("scene_change").model_copy(deep=True)
    # drawer (4.5, 1.25) -> (4.5, 0.75) from t = 3 s, here over 1 s to see it move
    scenario.events[0] = scenario.events[0].model_copy(update={"duration": 1.0})
    settings = _settings(depth_noise_sigma=0.0)
    with SimWorld(scenario, settings) as world:
        cols_before = np.flatnonzero((world.render().instance == 0).any(axis=0))
        log: dict[int, tuple[float, float]] = {}
        records = []
        for k in range(1, 41):
            records += world.step((0.0, 0.0, 0.0))
            drawer = world.truth().objects[0]
            log[k] = (drawer.position[0], drawer.position[1])
        cols_after = np.flatnonzero((world.render().instance == 0).any(axis=0))
    assert log[14] == (4.5, 1.25)  # t = 2.8 s: not yet
    assert log[15] == pytest.approx((4.5, 1.25))  # t = 3.0 s: starts
    assert log[18] == pytest.approx((4.5, 1.25 - 0.5 * 0.6))  # t = 3.6 s: 60 % of the way
    assert log[20] == (4.5, 0.75)  # t = 4.0 s: arrived, exactly
    assert log[40] == (4.5, 0.75)
    moves = [(r.kind, r.object_name, round(r.time, 6)) for r in records]
    assert moves == [("object_move_started", "drawer", 3.0), ("object_moved", "drawer", 4.0)]
    assert records[1].position == (4.5, 0.75, 0.375)
    # the rendered body moved too: toward the image centre (the robot looks along +x)
    assert cols_after.mean() > cols_before.mean() + 5


def test_goal_reached_is_reported_once() -> None:
    scenario = load_scenario("corridor")
    with SimWorld(scenario, _settings()) as world:
        ends = []
        for _ in range(100):
            x, y = world.truth().robot.x, world.truth().robot.y
            gx, gy = scenario.goal.position
            ends += [r for r in world.step((gx - x, gy - y, 0.0)) if r.kind == "scenario_end"]
        assert [r.reason for r in ends] == ["goal_reached"]
        assert world.ended == "goal_reached"
        assert world.truth().ended == "goal_reached"
        # 7.5 m at 0.1 m per step (75 steps), then the gap shrinks by 0.8 per step: 0.16 < 0.2
        assert ends[0].time == pytest.approx(0.2 * 80)
        assert world.truth().collisions == 0


def test_timeout_is_reported_at_max_time() -> None:
    with SimWorld(load_scenario("corridor"), _settings(max_time=1.0)) as world:
        reasons = [
            (round(r.time, 6), r.reason) for _ in range(10) for r in world.step((0.0, 0.0, 0.0))
        ]
    assert reasons == [(1.0, "timeout")]


# --- commands and odometry --------------------------------------------------------------


def test_velocity_commands_are_clipped_to_the_limits() -> None:
    settings = _settings(limits={"vx_max": 0.5, "vy_max": 0.3, "omega_max": 1.0})
    with SimWorld(load_scenario("narrow_gap"), settings) as world:
        world.step((2.0, -2.0, 9.0))
        pose = world.truth().robot
    assert (pose.x, pose.y, pose.theta) == pytest.approx((0.1, -0.06, 0.2))


def test_bad_command_names_the_argument() -> None:
    with SimWorld(load_scenario("corridor"), _settings()) as world:
        with pytest.raises(SimulatorError, match="cmd"):
            world.step((math.nan, 0.0, 0.0))
        with pytest.raises(SimulatorError, match="dt"):
            world.step((0.0, 0.0, 0.0), dt=0.0)


def test_odometry_drifts_by_the_configured_amount() -> None:
    exact = OdometrySettings(
        trans_mult_sigma=0.0, rot_mult_sigma=0.0, trans_add_sigma=0.0, rot_add_sigma=0.0
    )
    cmds = [(0.4, 0.1, 0.3)] * 40 + [(0.0, 0.0, 0.0)] * 10
    with SimWorld(load_scenario("scene_change"), _settings(odometry=exact)) as world:
        for cmd in cmds:
            world.step(cmd)
            odo, true = world.odometry(), world.truth().robot
            assert (odo.x, odo.y, odo.theta) == pytest.approx((true.x, true.y, true.theta))
    # drift: 5 % relative noise on each 0.1 m step, nothing else
    drift = OdometrySettings(
        trans_mult_sigma=0.05, rot_mult_sigma=0.0, trans_add_sigma=0.0, rot_add_sigma=0.0
    )
    far_wall = {"name": "w", "class": "wall", "size": [0.2, 9.0, 1.0], "position": [500.0, 0.0]}
    with SimWorld(_scene([far_wall]), _settings(odometry=drift, seed=5)) as world:
        increments = []
        for _ in range(2000):
            before = world.odometry().x
            world.step((0.5, 0.0, 0.0))
            increments.append(world.odometry().x - before)
            assert world.odometry().y == 0.0 and world.odometry().theta == 0.0
        odo_x = world.odometry().x
        world.step((0.0, 0.0, 0.0))
        assert world.odometry().x == odo_x  # no drift while standing still
        true_x = world.truth().robot.x
    assert true_x == pytest.approx(200.0)
    assert np.mean(increments) == pytest.approx(0.1, abs=3 * 0.005 / math.sqrt(2000))
    assert np.std(increments) == pytest.approx(0.05 * 0.1, rel=0.05)
    assert odo_x != true_x


def test_egl_renderer_agrees_with_its_intrinsics_and_depth() -> None:
    """The EGL plugin (software GL here) samples pixel centres; depth is 24-bit."""
    th = 0.3
    scene = _scene([_wall_ahead(3.0, height=3.0)], robot={"start": [0.0, 0.0, th]})
    with SimWorld(scene, _settings(depth_noise_sigma=0.0, renderer="egl")) as world:
        if world.renderer_used != "egl":
            pytest.skip("the EGL renderer plugin does not load on this machine")
        frame = world.render()
    K = frame.intrinsics
    assert (K.cx, K.cy) == (79.5, 59.5)
    fx, cx = _fit_fx_cx(frame.depth, th)
    assert fx == pytest.approx(K.fx, rel=1e-3)
    assert cx == pytest.approx(K.cx, abs=0.05)
    assert (frame.instance[: K.height // 2] == 0).all()  # wall above the horizon
