"""The planner's pure core: cost map, search (against scipy's Dijkstra), shortening,
replanning rules, and a dead end in the core alone."""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt
import pytest

from services.foundation.arrays import FloatArray
from services.planner.config import PlannerSettings
from services.planner.costmap import Penalty, band_density, build_costmap, pool_min
from services.planner.errors import PlannerError
from services.planner.replan import GlobalPlanner, Plan, PlanRequest
from services.planner.search import path_cost, plan
from tests.planner.csgraph_reference import csgraph_distance

S = PlannerSettings()
RES = 0.05
CUTOFF = 1.8


def xy(p: FloatArray) -> tuple[float, float]:
    """The point ``p`` [x, y] (m) as a cost map takes its include and escape points."""
    return float(p[0]), float(p[1])


def field(
    n: int, boxes: list[tuple[float, float, float, float, float, float]]
) -> npt.NDArray[np.float32]:
    """h (n, n) at 5 cm from origin (0, 0) for axis-aligned boxes (x0, y0, x1, y1, slope,
    bias): h = min_i slope_i * dist_i - bias_i, cut at CUTOFF (distance 0 inside)."""
    yy, xx = np.mgrid[0:n, 0:n] * RES
    h: FloatArray = np.full((n, n), CUTOFF)
    for x0, y0, x1, y1, slope, bias in boxes:
        dx = np.maximum(np.maximum(x0 - xx, xx - x1), 0.0)
        dy = np.maximum(np.maximum(y0 - yy, yy - y1), 0.0)
        h = np.minimum(h, slope * np.hypot(dx, dy) - bias)
    return np.minimum(h, CUTOFF).astype(np.float32)


def test_band_density_blocks_rises_and_is_free_at_the_cutoff() -> None:
    h = np.array([-0.1, 0.0, 0.3, 0.9, 1.5, 1.8, 2.5, np.nan])
    d = band_density(h, CUTOFF, S)
    assert np.isinf(d[[0, 1, 7]]).all()  # h <= 0 (and NaN) blocked
    assert np.all(np.diff(d[2:6]) < 0)  # rises as h falls inside the band
    assert d[5] == d[6] == 1.0
    assert d[2] == pytest.approx(1 + S.band_weight * ((CUTOFF - 0.3) / CUTOFF) ** 2)


def test_pooling_keeps_the_smallest_h_so_one_blocked_cell_blocks_its_block() -> None:
    h = np.full((5, 7), 1.0)
    h[3, 6] = -0.2
    pooled = pool_min(h, 2)
    assert pooled.shape == (3, 4)
    assert pooled[1, 3] == -0.2 and np.count_nonzero(pooled < 0) == 1


def test_window_holds_robot_and_goal_and_prices_the_unknown() -> None:
    h = np.full((20, 20), CUTOFF, dtype=np.float32)  # 1 m x 1 m of free map at the origin
    s = PlannerSettings(unobserved_cost=3.0, window_margin=0.5)
    cmap = build_costmap(h, (0.0, 0.0), RES, CUTOFF, s, include=[(0.5, 0.5), (4.0, -2.0)])
    assert cmap.resolution == pytest.approx(0.1)
    for p in ((4.5, -2.5), (0.0, 0.0)):
        assert cmap.inside(cmap.cell(p))
    assert cmap.sample(np.array([[0.5, 0.5], [3.0, -1.0]])).tolist() == [1.0, 3.0]


def test_window_over_max_cells_is_refused_by_name() -> None:
    h = np.full((10, 10), CUTOFF, dtype=np.float32)
    with pytest.raises(PlannerError, match="max_cells"):
        build_costmap(
            h, (0, 0), RES, CUTOFF, PlannerSettings(max_cells=100), include=[(0, 0), (50, 50)]
        )


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_search_cost_equals_scipy_dijkstra_on_random_maps(seed: int) -> None:
    rng = np.random.default_rng(seed)
    boxes = []
    for _ in range(6):
        x, y = rng.uniform(1.0, 3.8, 2)
        w, hh = rng.uniform(0.1, 0.6, 2)
        boxes.append((x, y, x + w, y + hh, rng.uniform(2.0, 3.0), rng.uniform(0.2, 0.6)))
    h = field(100, boxes)
    start, goal = np.array([0.2, 0.2]), np.array([4.8, 4.8])
    cmap = build_costmap(h, (0, 0), RES, CUTOFF, S, include=[xy(start), xy(goal)])
    r = plan(cmap, start, goal, S)
    ref = csgraph_distance(cmap, cmap.cell(start), cmap.cell(goal))
    assert math.isfinite(ref) and r.status == "ok"
    assert r.cell_cost == pytest.approx(ref, rel=1e-9)
    # the shortened path is free, no costlier than the tolerance allows, and not longer
    cost, blocked = path_cost(cmap, r.waypoints)
    assert not blocked
    assert cost <= ref * (1 + S.shortcut_tolerance) * 1.05
    assert r.length <= r.cells * cmap.resolution * math.sqrt(2)


def test_free_space_path_is_the_straight_line() -> None:
    h = np.full((100, 100), CUTOFF, dtype=np.float32)
    start, goal = np.array([0.3, 0.4]), np.array([4.1, 3.3])
    cmap = build_costmap(h, (0, 0), RES, CUTOFF, S, include=[xy(start), xy(goal)])
    r = plan(cmap, start, goal, S)
    assert r.status == "ok" and r.waypoints.shape == (2, 2)
    assert r.length == pytest.approx(float(np.hypot(*(goal - start))), rel=1e-9)
    assert r.cost == pytest.approx(r.length)


def test_wall_with_a_gap_is_passed_through_the_gap() -> None:
    # wall at x = 2.5 across the map except a 1.6 m gap around y = 3.5 (static: slope 3)
    h = field(100, [(2.4, -1.0, 2.6, 2.7, 3.0, 0.75), (2.4, 4.3, 2.6, 6.0, 3.0, 0.75)])
    start, goal = np.array([0.5, 1.0]), np.array([4.5, 1.0])
    cmap = build_costmap(
        h, (0, 0), RES, CUTOFF, PlannerSettings(window_margin=0.0), include=[xy(start), xy(goal)]
    )
    r = plan(cmap, start, goal, S)
    assert r.status == "ok"
    crossing = r.waypoints[np.argmin(np.abs(r.waypoints[:, 0] - 2.5))]
    dense = np.concatenate(
        [np.linspace(a, b, 50) for a, b in zip(r.waypoints[:-1], r.waypoints[1:], strict=True)]
    )
    at_wall = dense[np.abs(dense[:, 0] - 2.5) < 0.05]
    assert np.all((at_wall[:, 1] > 2.7) & (at_wall[:, 1] < 4.3)), crossing
    # in the gap it keeps to the middle (cost rises toward either side)
    assert abs(float(np.mean(at_wall[:, 1])) - 3.5) < 0.25


def test_goal_inside_an_obstacle_is_goal_blocked_and_an_enclosed_goal_no_path() -> None:
    h = field(100, [(2.0, 2.0, 3.0, 3.0, 3.0, 0.75)])
    cmap = build_costmap(h, (0, 0), RES, CUTOFF, S, include=[(0.5, 0.5), (2.5, 2.5)])
    assert plan(cmap, np.array([0.5, 0.5]), np.array([2.5, 2.5]), S).status == "goal_blocked"
    # a ring of obstacle around (2.5, 2.5): the centre is free but unreachable
    yy, xx = np.mgrid[0:100, 0:100] * RES
    r = np.hypot(xx - 2.5, yy - 2.5)
    ring = np.where(np.abs(r - 1.0) < 0.2, -0.5, CUTOFF).astype(np.float32)
    cmap = build_costmap(ring, (0, 0), RES, CUTOFF, S, include=[(0.2, 0.2), (2.5, 2.5)])
    assert plan(cmap, np.array([0.2, 0.2]), np.array([2.5, 2.5]), S).status == "no_path"


def test_path_keeps_more_room_from_the_likely_dynamic_object() -> None:
    # two 4 m long objects 1.8 m apart; a likely-dynamic one has bias lambda_s b, so its h
    # is lower at the same distance. Equal h is at y = 2.875, 0.125 m below the middle;
    # the path shifts toward it, against the cost of its length.
    def crossing(upper_bias: float) -> float:
        h = field(120, [(1.0, 3.9, 5.0, 4.4, 3.0, upper_bias), (1.0, 1.6, 5.0, 2.1, 3.0, 0.75)])
        start, goal = np.array([0.0, 3.0]), np.array([6.0, 3.0])
        cmap = build_costmap(h, (0, 0), RES, CUTOFF, S, include=[xy(start), xy(goal)])
        r = plan(cmap, start, goal, S)
        dense = np.concatenate(
            [np.linspace(a, b, 100) for a, b in zip(r.waypoints[:-1], r.waypoints[1:], strict=True)]
        )
        return float(np.interp(3.0, dense[:, 0], dense[:, 1]))

    assert crossing(0.75) == pytest.approx(3.0, abs=0.01)  # both static: the middle
    assert 2.875 - 0.01 < crossing(1.5) < 3.0 - 0.05  # upper likely-dynamic: lower


def u_field() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A U of static shelving opening toward -x (arms y = +-1.7, back at x = 5..5.4),
    robot at (0.5, 0), goal straight behind it at (7.5, 0); walls at y = +-3.7."""
    boxes = [
        (5.0, -1.9, 5.4, 1.9, 3.0, 0.75),
        (3.0, 1.5, 5.4, 1.9, 3.0, 0.75),
        (3.0, -1.9, 5.4, -1.5, 3.0, 0.75),
        (-1.0, 3.8, 9.0, 3.9, 3.0, 0.75),
        (-1.0, -3.9, 9.0, -3.8, 3.0, 0.75),
    ]
    n = 180
    yy, xx = np.mgrid[0:n, 0:n] * RES + np.array([-4.5, -0.5])[:, None, None]
    h = np.full((n, n), CUTOFF)
    for x0, y0, x1, y1, slope, bias in boxes:
        dx = np.maximum(np.maximum(x0 - xx, xx - x1), 0.0)
        dy = np.maximum(np.maximum(y0 - yy, yy - y1), 0.0)
        h = np.minimum(h, slope * np.hypot(dx, dy) - bias)
    return np.minimum(h, CUTOFF).astype(np.float32), np.array([0.5, 0.0]), np.array([7.5, 0.0])


def test_dead_end_path_goes_round_an_arm_of_the_u() -> None:
    h, start, goal = u_field()
    origin = (-0.5, -4.5)
    cmap = build_costmap(h, origin, RES, CUTOFF, S, include=[xy(start), xy(goal)])
    r = plan(cmap, start, goal, S)
    assert r.status == "ok"
    assert np.max(np.abs(r.waypoints[:, 1])) > 1.9 + 0.4  # outside an arm, in the passage
    _, blocked = path_cost(cmap, r.waypoints)
    assert not blocked


def request(
    h: np.ndarray,
    stamp: float,
    robot: tuple[float, float] = (0.5, 0.0),
    goal: tuple[float, float] | None = (7.5, 0.0),
    stuck: bool = False,
    seq: int = 0,
) -> PlanRequest:
    return PlanRequest(
        h=h,
        origin=(-0.5, -4.5),
        resolution=RES,
        cutoff=CUTOFF,
        library_seq=seq,
        stamp=stamp,
        robot=robot,
        goal=goal,
        stuck=stuck,
    )


def planned(gp: GlobalPlanner, req: PlanRequest) -> tuple[Plan, bool]:
    """The plan in force after ``req``, and whether ``req`` searched it."""
    out = gp.update(req)
    assert out.plan is not None and out.status == out.plan.search.status
    return out.plan, out.replanned


def test_replan_rules_keep_goal_map_age_stuck() -> None:
    h, _, _ = u_field()
    gp = GlobalPlanner(PlannerSettings(replan_period=5.0))
    first, searched = planned(gp, request(h, 0.0))
    assert searched and first.reason == "first" and first.search.status == "ok"
    kept, searched = planned(gp, request(h, 0.2, robot=(0.6, 0.0), seq=1))
    assert not searched and kept is first and kept.planned_stamp == 0.0 and kept.library_seq == 0
    moved, searched = planned(gp, request(h, 0.4, goal=(7.5, 1.0), seq=2))
    assert searched and moved.reason == "goal" and moved.goal == (7.5, 1.0)
    # an object appears across the path: the map rule replans around it
    way = moved.search.waypoints
    mid = way[len(way) // 2] if len(way) > 2 else 0.5 * (way[0] + way[1])
    blocked = h.copy()
    yy, xx = np.mgrid[0 : h.shape[0], 0 : h.shape[1]] * RES + np.array([-4.5, -0.5])[:, None, None]
    blocked[np.hypot(xx - mid[0], yy - mid[1]) < 0.3] = -0.5
    hit, searched = planned(gp, request(blocked, 0.6, seq=3, goal=(7.5, 1.0)))
    assert searched and hit.reason == "map"
    assert not path_cost(gp.last_costmap, hit.search.waypoints)[1]  # type: ignore[arg-type]
    old, searched = planned(gp, request(blocked, 5.6, seq=4, goal=(7.5, 1.0)))
    assert searched and old.reason == "age"
    stuck, searched = planned(gp, request(blocked, 5.8, seq=5, goal=(7.5, 1.0), stuck=True))
    assert searched and stuck.reason == "stuck" and len(gp.stuck_at) == 1
    again, searched = planned(gp, request(blocked, 6.0, seq=6, goal=(7.5, 1.0), stuck=True))
    assert again is stuck and not searched  # same place, just penalised
    none = gp.update(request(h, 6.2, goal=None))
    assert none.status == "no_goal" and none.plan is None and gp.current is None


def test_stuck_region_moves_the_path_away() -> None:
    h, start, goal = u_field()
    plain = build_costmap(h, (-0.5, -4.5), RES, CUTOFF, S, include=[xy(start), xy(goal)])
    before = plan(plain, start, goal, S)
    side = float(np.sign(before.waypoints[np.argmax(np.abs(before.waypoints[:, 1])), 1]))
    # penalise where the path passes its arm: the new path takes the other passage
    pen = Penalty(4.2, side * 2.85, 1.0, 1000.0)
    cmap = build_costmap(
        h, (-0.5, -4.5), RES, CUTOFF, S, include=[xy(start), xy(goal)], penalties=[pen]
    )
    after = plan(cmap, start, goal, S)
    other = after.waypoints[np.argmax(np.abs(after.waypoints[:, 1])), 1]
    assert np.sign(other) == -side


def test_a_robot_in_a_blocked_cell_can_leave_it() -> None:
    h = field(100, [(2.0, 2.0, 3.0, 3.0, 3.0, 0.75)])
    start = np.array([1.8, 2.5])  # inside the unsafe band, h < 0
    goal = np.array([0.3, 0.3])
    cmap = build_costmap(
        h, (0, 0), RES, CUTOFF, S, include=[xy(start), xy(goal)], escape_from=xy(start)
    )
    r = plan(cmap, start, goal, S)
    assert r.status == "ok" and np.allclose(r.waypoints[0], start)


def test_two_planners_fed_the_same_requests_agree_exactly() -> None:
    h, _, _ = u_field()
    reqs = [
        request(h, 0.2 * k, robot=(0.5 + 0.05 * k, 0.01 * k), seq=k, stuck=k == 7)
        for k in range(12)
    ]
    a, b = GlobalPlanner(S), GlobalPlanner(S)
    for r in reqs:
        (x, x_searched), (y, y_searched) = planned(a, r), planned(b, r)
        assert x.reason == y.reason and x_searched == y_searched
        assert np.array_equal(x.search.waypoints, y.search.waypoints)
