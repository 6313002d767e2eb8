"""The dashboard's pure cores, with numbers: contours, TSDF surface, colours, histories,
health, geometry, controls and plots."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from schemas.messages import ServiceStatus
from services.dashboard import colors, contours, geometry, panels
from services.dashboard.config import DashboardSettings
from services.dashboard.controls import (
    goal_from_click,
    load_scenario_reset,
    scenario_goal,
    settings_update,
    sim_control,
)
from services.dashboard.errors import DashboardError
from services.dashboard.health import HealthTable, health_markdown
from services.dashboard.history import SeriesHistory, TrajectoryBuffer
from services.dashboard.plots import render_plot
from services.dashboard.state import DashboardState
from services.dashboard.surface import subsample_indices, tsdf_surface_points
from tests.dashboard.fixtures import box_sdf, box_tsdf, cbf_grid
from tests.schemas.samples import path, velocity_command


def grid_xy(
    nx: int, ny: int, origin: tuple[float, float], res: float
) -> tuple[np.ndarray, np.ndarray]:
    return np.meshgrid(origin[0] + np.arange(nx) * res, origin[1] + np.arange(ny) * res)


# -- contours ---------------------------------------------------------------------------
def test_zero_contour_of_a_linear_field_lies_exactly_on_h_zero() -> None:
    origin, res = (-1.0, -2.0), 0.1
    X, Y = grid_xy(31, 41, origin, res)
    h = 0.8 * (X - 0.337) + 0.3 * (Y + 0.5)  # linear: interpolation is exact
    seg = contours.marching_squares(h, 0.0, origin, res)
    pts = seg.reshape(-1, 2)
    np.testing.assert_allclose(0.8 * (pts[:, 0] - 0.337) + 0.3 * (pts[:, 1] + 0.5), 0.0, atol=1e-12)
    # one segment per cell row the line crosses, consecutive segments share end points
    assert seg.shape[0] >= 40
    assert np.linalg.norm(seg[:, 1] - seg[:, 0], axis=1).max() <= res * math.sqrt(2) + 1e-12


def test_zero_contour_of_a_circle_is_within_a_cell_of_h_zero() -> None:
    origin, res = (-2.0, -2.0), 0.05
    X, Y = grid_xy(81, 81, origin, res)
    h = np.hypot(X - 0.11, Y + 0.07) - 1.0
    seg = contours.marching_squares(h.astype(np.float32), 0.0, origin, res)
    r = np.hypot(seg[..., 0] - 0.11, seg[..., 1] + 0.07)
    assert np.abs(r - 1.0).max() < 0.002  # chord error of a 1 m circle at 5 cm cells
    # the contour closes: every end point is shared by exactly two segments
    keys, counts = np.unique(np.round(seg.reshape(-1, 2), 9), axis=0, return_counts=True)
    assert (counts == 2).all() and keys.shape[0] == seg.shape[0]
    length = np.linalg.norm(seg[:, 1] - seg[:, 0], axis=1).sum()
    assert length == pytest.approx(2 * math.pi, rel=2e-3)


def test_saddle_cell_gives_two_segments_and_nan_cells_none() -> None:
    h = np.array([[1.0, -1.0], [-1.0, 1.0]])
    seg = contours.marching_squares(h, 0.0, (0.0, 0.0), 1.0)
    assert seg.shape == (2, 2, 2)
    assert set(map(tuple, np.round(seg.reshape(-1, 2), 9))) == {
        (0.5, 0.0),
        (1.0, 0.5),
        (0.5, 1.0),
        (0.0, 0.5),
    }
    h[0, 0] = np.nan
    assert contours.marching_squares(h, 0.0, (0.0, 0.0), 1.0).shape == (0, 2, 2)


def test_contours_of_the_fixture_cbf_sit_where_math_md_says() -> None:
    g = cbf_grid()
    o, res = (g.origin[0], g.origin[1]), g.resolution
    zero = contours.marching_squares(g.h, 0.0, o, res).reshape(-1, 2)
    # static drawer, E[v]=0.95, s=1: zero contour at theta_zero + b/(lambda_c E[v]) from
    # the face; dynamic (s=0, E[v]=0.6): theta_zero + lambda_s b/(lambda_c E[v])
    d_static = box_sdf(zero, np.array([3.0, -1.25]), np.full(2, 0.25))
    d_dyn = box_sdf(zero, np.array([3.0, 1.25]), np.full(2, 0.25))
    near_static = d_static < d_dyn
    np.testing.assert_allclose(d_static[near_static], 0.15 + 0.75 / 2.85, atol=res)
    np.testing.assert_allclose(d_dyn[~near_static], 0.15 + 1.5 / 1.8, atol=res)
    level = contours.cutoff_level(g.h, g.params.cutoff)
    assert 1.8 - 0.2 < level < 1.8
    cut = contours.marching_squares(g.h, level, o, res).reshape(-1, 2)
    d_cut = np.minimum(
        box_sdf(cut, np.array([3.0, -1.25]), np.full(2, 0.25)),
        box_sdf(cut, np.array([3.0, 1.25]), np.full(2, 0.25)),
    )
    # static cutoff contour theta_zero + (cutoff + b)/(lambda_c E[v]) = 1.045 m,
    # the dynamic one 0.15 + 3.3/1.8 = 1.983 m; drawn at most ~a cell inside
    assert d_cut.min() > 1.045 - 2 * res and d_cut.max() < 1.983 + res


def test_region_boundaries_and_labels() -> None:
    oid = np.zeros((4, 6), np.int32)
    oid[:, 3:] = 7
    mask = np.ones_like(oid, bool)
    seg = contours.region_boundaries(oid, mask, (1.0, 2.0), 0.5)
    assert seg.shape == (4, 2, 2)
    np.testing.assert_allclose(seg[..., 0], 1.0 + 2.5 * 0.5)  # between ix 2 and 3
    mask[:2] = False
    assert contours.region_boundaries(oid, mask, (1.0, 2.0), 0.5).shape == (2, 2, 2)
    h = np.where(oid == 0, -0.5, 1.0).astype(np.float32)
    h[0, 0] = 2.0  # at the cutoff: not part of any region
    labels = contours.region_labels(oid, h, 2.0, (1.0, 2.0), 0.5)
    assert [(r.object_id, r.cells) for r in labels] == [(0, 11), (7, 12)]
    assert labels[0].min_h == -0.5 and labels[1].min_h == 1.0
    for r in labels:
        ix, iy = round((r.x - 1.0) / 0.5), round((r.y - 2.0) / 0.5)
        assert oid[iy, ix] == r.object_id  # the label sits on its own region


# -- TSDF surface -----------------------------------------------------------------------
def test_box_tsdf_surface_points_lie_on_the_box_faces() -> None:
    t = box_tsdf((1.0, -2.0, 0.5), 0.25, voxel=0.05)
    pts = tsdf_surface_points(t.origin, t.voxel_size, t.distance, t.weight)
    d = box_sdf(pts.astype(np.float64), np.array([1.0, -2.0, 0.5]), np.full(3, 0.25))
    assert np.abs(d).max() < 0.05
    # every face is covered: the extremes reach each face plane within a voxel
    np.testing.assert_allclose(pts.min(axis=0), [0.75, -2.25, 0.25], atol=0.05)
    np.testing.assert_allclose(pts.max(axis=0), [1.25, -1.75, 0.75], atol=0.05)
    # on a 5 cm grid the faces at +-0.25 fall on voxel centres: 11x11 per face shell
    assert pts.shape[0] == 11**3 - 9**3
    w = t.weight.copy()
    w[:, :, : w.shape[2] // 2] = 0.0  # lower half unobserved
    half = tsdf_surface_points(t.origin, t.voxel_size, t.distance, w)
    assert half[:, 2].min() >= t.origin[2] + (w.shape[2] // 2) * 0.05 - 1e-6


def test_surface_rejects_bad_input_and_subsamples_evenly() -> None:
    with pytest.raises(DashboardError, match="weight"):
        tsdf_surface_points(
            [0, 0, 0], 0.1, np.zeros((2, 2, 2), np.float32), np.zeros((2, 2), np.float32)
        )
    with pytest.raises(DashboardError, match="voxel_size"):
        tsdf_surface_points([0, 0, 0], 0.0, np.zeros((2, 2, 2)), np.zeros((2, 2, 2)))
    idx = subsample_indices(1000, 10)
    assert idx.size == 10 and idx[0] == 0 and idx[-1] == 999
    assert subsample_indices(5, 10).tolist() == [0, 1, 2, 3, 4]


# -- colours ----------------------------------------------------------------------------
def test_consistency_colours_run_red_yellow_green() -> None:
    c = colors.consistency_colors([-1.0, 0.0, 0.25, 0.5, 1.0, 2.0])
    assert c[0].tolist() == c[1].tolist() == [215, 48, 39]
    assert c[3].tolist() == [240, 200, 40]
    assert c[4].tolist() == c[5].tolist() == [26, 152, 80]
    assert c[2].tolist() == [228, 124, 40]  # halfway between red and yellow
    assert len(colors.consistency_legend(5)) == 5


def test_heatmap_marks_unsafe_cautious_and_transparent_cells() -> None:
    h = np.array([[-1.5, -0.01, 0.0, 0.9, np.float32(1.8), 3.0]], dtype=np.float32)
    img = colors.h_heatmap(h, cutoff=1.8, bias=1.5, alpha=0.8)
    assert img.shape == (1, 6, 4)
    assert img[0, 0, :3].tolist() == [110, 0, 10]  # deepest: dark red
    assert img[0, 0, 3] == img[0, 1, 3] == 204  # unsafe opacity = alpha
    assert img[0, 2, :3].tolist() == [250, 140, 40]  # at h = 0: orange
    assert img[0, 3, 3] == round(255 * 0.8 * (1 - 0.75 * 0.5))
    assert img[0, 4, 3] == 0 and img[0, 5, 3] == 0  # at/above the cutoff: transparent
    with pytest.raises(DashboardError, match="cutoff"):
        colors.h_heatmap(h, cutoff=0.0, bias=1.0)


def test_depth_colourisation() -> None:
    d = np.array([[0.0, np.nan, 0.001, 4.0, 8.0, 20.0]], dtype=np.float32)
    c = colors.colorize_depth(d, 8.0)
    assert c[0, 0].tolist() == c[0, 1].tolist() == [0, 0, 0]
    assert c[0, 2].tolist() == [253, 231, 37]
    assert c[0, 3].tolist() == [33, 145, 140]
    assert c[0, 4].tolist() == c[0, 5].tolist() == [68, 1, 84]


def test_class_colours() -> None:
    assert colors.class_color("drawer_wheeled") == (217, 64, 38)
    assert colors.class_color("mystery") == colors.class_color("mystery")
    cc = colors.class_colors(["wall", "chair"], [2, 1])
    assert cc.shape == (3, 3) and cc[2].tolist() == list(colors.class_color("chair"))


# -- histories --------------------------------------------------------------------------
def test_trajectory_buffer_is_bounded_skips_still_poses_and_resets_on_restart() -> None:
    b = TrajectoryBuffer(maxlen=5, min_step=0.05)
    for k in range(10):
        b.append(0.1 * k, 0.1 * k, 0.0)
    assert len(b) == 5 and b.xy()[0, 0] == pytest.approx(0.5)
    assert not b.append(1.0, 0.92, 0.0)  # 2 cm from the last: skipped
    assert b.segments(0.02).shape == (4, 2, 3)
    assert b.segments(0.02)[0, 0].tolist() == pytest.approx([0.5, 0.0, 0.02])
    v = b.version
    b.append(0.0, 3.0, 3.0)  # stamp went back: the simulation restarted
    assert len(b) == 1 and b.version > v


def test_series_history_keeps_a_window_of_sim_time() -> None:
    s = SeriesHistory(window=10.0)
    for k in range(30):
        s.add("#1 wall", float(k), 0.5)
    s.add("#2 cart", 29.0, 0.1)
    t, v = s.series("#1 wall")
    assert t[0] == 19.0 and t[-1] == 29.0 and v.size == 11
    assert s.labels() == ["#1 wall", "#2 cart"]
    s.add("#1 wall", 1.0, 0.2)  # restart
    assert s.labels() == ["#1 wall"] and len(s) == 1


# -- health -----------------------------------------------------------------------------
def test_health_table_states() -> None:
    table = HealthTable(["simulator", "cbf", "mapper"], status_timeout=3.0)
    table.set_alive({"simulator", "mapper", "dashboard"})
    table.update_status(
        ServiceStatus(
            service="simulator",
            state="running",
            rate_hz=5.0,
            counters={"received": 9, "rejected": 3},
        ),
        now=100.0,
    )
    table.update_status(
        ServiceStatus(
            service="mapper", state="degraded", rate_hz=1.0, last_error="step: ValueError: bad"
        ),
        now=90.0,
    )
    rows = {r.service: r for r in table.rows(now=101.0)}
    assert [r.service for r in table.rows(101.0)] == ["simulator", "cbf", "mapper", "dashboard"]
    assert rows["simulator"].state == "running" and rows["simulator"].rejected == 3
    assert not rows["simulator"].ok  # rejected messages
    assert rows["cbf"].state == "down" and not rows["cbf"].alive
    assert rows["mapper"].state == "stale" and rows["mapper"].status_age == 11.0
    assert rows["dashboard"].state == "no status"
    md = health_markdown(table.rows(101.0))
    assert "| 🔴 cbf | down |" in md and "5.0 Hz" in md and "ValueError: bad" in md


# -- geometry and controls --------------------------------------------------------------
def test_ray_floor_and_click_goal() -> None:
    assert geometry.ray_floor((0, -5, 5), (0.5, 0.5, -0.5)) == pytest.approx((5.0, 0.0))
    assert geometry.ray_floor((0, 0, 5), (1, 0, 0)) is None  # parallel
    assert geometry.ray_floor((0, 0, 5), (0, 0, 1)) is None  # away
    g = goal_from_click((1.0, 2.0, 4.0), (0.0, 0.6, -0.8), tolerance=0.3)
    assert g is not None and (g.x, g.y, g.tolerance) == pytest.approx((1.0, 5.0, 0.3))


def test_quaternions_and_boxes() -> None:
    rng = np.random.default_rng(1)
    for _ in range(20):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        w, x, y, z = q
        R = np.array(
            [
                [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
            ]
        )
        got = np.array(geometry.matrix_to_quaternion(R))
        np.testing.assert_allclose(got, q * np.sign(w), atol=1e-9)
    assert geometry.yaw_quaternion(math.pi / 2) == pytest.approx(
        (math.sqrt(0.5), 0.0, 0.0, math.sqrt(0.5))
    )
    e = geometry.box_edges([1.0, 2.0, 0.5], math.pi / 6, [0.4, 1.0, 1.0])
    lengths = sorted(np.round(np.linalg.norm(e[:, 1] - e[:, 0], axis=1), 5).tolist())
    assert e.shape == (12, 2, 3)
    assert lengths == pytest.approx([0.4] * 4 + [1.0] * 8, abs=1e-6)
    assert geometry.vertical_fov(240, 120.0) == pytest.approx(math.pi / 2)


def test_settings_updates_are_validated() -> None:
    u = settings_update("cbf", {"lambda_c": 2.5, "mode": "geometric"})
    assert u.service == "cbf" and u.values == {"lambda_c": 2.5, "mode": "geometric"}
    assert settings_update("controller", {"gamma_bar": 0.03}).values == {"gamma_bar": 0.03}
    with pytest.raises(DashboardError, match=r"cbf\.lambda_c: 20\.0 outside"):
        settings_update("cbf", {"lambda_c": 20.0})
    with pytest.raises(DashboardError, match=r"cbf\.mode"):
        settings_update("cbf", {"mode": "fancy"})
    with pytest.raises(DashboardError, match=r"controller\.horizon: not a live setting"):
        settings_update("controller", {"horizon": 3})
    with pytest.raises(DashboardError, match="service"):
        settings_update("mapper", {"x": 1})
    assert sim_control("trigger_event", 2).event == 2
    assert sim_control("pause").action == "pause"
    with pytest.raises(DashboardError, match="event"):
        sim_control("pause", 1)


def test_load_scenario_reset_refuses_what_would_not_start_and_names_the_field() -> None:
    reset = load_scenario_reset(" corridor ", 4, run_id="r1")
    assert reset.run_id == "r1"
    assert reset.settings["simulator"]["seed"] == 4
    assert str(reset.settings["simulator"]["scenario"]).endswith("compose/scenarios/corridor.toml")
    assert load_scenario_reset("corridor", 0).run_id.startswith("dashboard-")
    for name, seed, field in (
        ("", 0, "scenario"),
        ("corridor", -1, "seed"),
        ("nope", 0, "scenario"),
    ):
        with pytest.raises(DashboardError, match=f"^{field}:"):
            load_scenario_reset(name, seed)
    goal = scenario_goal("narrow_gap")
    assert (goal.x, goal.y, goal.tolerance) == (6.0, 0.0, 0.2)


def test_load_scenario_checks_against_the_class_table_of_the_stack(tmp_path: Path) -> None:
    classes = tmp_path / "office.toml"
    classes.write_text('[classes.sofa]\nstationarity = "static"\ncolor = [0.55, 0.35, 0.25]\n')
    scene = tmp_path / "lounge.toml"
    scene.write_text(
        'name = "lounge"\n[robot]\nstart = [0.0, 0.0, 0.0]\n[goal]\nposition = [3.0, 0.0]\n'
        '[[objects]]\nname = "s"\nclass = "sofa"\nsize = [1.0, 0.5, 0.5]\nposition = [1.5, 1.5]\n'
    )
    unknown = r"(?s)^scenario: .*objects\[0\]\.class: unknown object class 'sofa'"
    with pytest.raises(DashboardError, match=unknown):
        load_scenario_reset(str(scene), 0)  # the shipped table has no sofa
    reset = load_scenario_reset(str(scene), 0, classes=str(classes))
    assert reset.settings["dashboard"]["scenario"] == str(scene.resolve())
    assert scenario_goal(str(scene), str(classes)).x == 3.0
    with pytest.raises(DashboardError, match=r"^classes:"):
        load_scenario_reset(str(scene), 0, classes=str(tmp_path / "missing.toml"))


# -- panels and plots -------------------------------------------------------------------
def test_panels_say_no_data_yet_before_a_stream_appears() -> None:
    assert "no data yet" in panels.objects_markdown(None)
    assert "no data yet" in panels.controller_markdown(None, None, [])
    assert "no data yet" in panels.events_markdown([])
    md = panels.streams_markdown({}, {}, ["cbf/grid"], 0.0)
    assert "| `cbf/grid` | 0 | | | _no data yet_ |" in md


def test_plot_renders_series_and_an_empty_plot() -> None:
    t = np.linspace(0, 10, 50)
    img = render_plot(
        {"#1 wall": (t, np.sin(t))},
        title="E[v]",
        ylabel="E[v]",
        width=300,
        height=160,
        colors={"#1 wall": (255, 0, 0)},
    )
    assert img.shape == (160, 300, 3) and img.dtype == np.uint8
    red = (img[..., 0] > 200) & (img[..., 1] < 60) & (img[..., 2] < 60)
    assert red.sum() > 100  # the line is drawn in its colour
    empty = render_plot({}, title="E[v]", ylabel="E[v]", width=300, height=160)
    assert empty.shape == (160, 300, 3) and not np.array_equal(empty, img)


def test_the_cbf_panel_says_when_the_map_is_not_current() -> None:
    params = {"lambda_c": 3.0, "lambda_s": 2.0, "bias": 0.75, "cutoff": 1.8, "theta_zero": 0.15}
    fresh = panels.cbf_markdown(params, "semantic", 7, None, 1.4)
    assert "library 7, t = 1.4 s" in fresh and "degraded" not in fresh
    reason = "library seq 9 rejected: objects: duplicate id 2"
    stale = panels.cbf_markdown(params, "semantic", 7, reason, 1.4)
    assert "CBF degraded: the map is not current" in stale and reason in stale


def test_controller_panel_counts_the_commands_before_the_first_frame_apart() -> None:
    state = DashboardState(DashboardSettings())
    for k, status in [(-1, "stale_input"), (-1, "stale_input"), (0, "ok"), (1, "slack")]:
        cmd = velocity_command(status=status, pose_seq=k, grid_seq=k, frame_seq=k)
        state.ingest("controller/cmd_vel", cmd, 0.0)
    assert state.command_status == {"ok": 1, "slack": 1} and state.waiting_commands == 2
    md = panels.controller_markdown(
        cmd, None, [1.0], state.command_status, None, state.waiting_commands
    )
    assert "- statuses so far: ok 1, slack 1 (2 before the first frame)" in md
    only = panels.controller_markdown(cmd, None, [], {}, None, 3)
    assert "- statuses so far: none (3 before the first frame)" in only


def test_controller_panel_shows_the_global_path_and_its_status() -> None:
    cmd = velocity_command(0.1, status="stuck", solve_ms=1.0, h=0.5, pose_seq=3, grid_seq=3)
    ok = path(length=5.66, planned_stamp=1.4, reason="map", frame_seq=9)  # 3 waypoints
    md = panels.controller_markdown(cmd, None, [1.0], None, ok)
    assert "status **stuck**" in md
    assert "global path **ok**: 5.66 m, 3 waypoints, planned at t = 1.4 s (map), frame 9" in md
    none = path(status="no_path", waypoints=np.zeros((0, 2)), length=0.0, cost=0.0, frame_seq=10)
    assert "global path **no_path** (frame 10)" in panels.controller_markdown(
        cmd, None, [], None, none
    )
    assert "no planner" in panels.controller_markdown(cmd, None, [])
