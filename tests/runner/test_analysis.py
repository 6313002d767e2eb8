"""Experiment numbers from recorded runs: region reach, consistency tracks, relabelling."""

from __future__ import annotations

import tomllib
from pathlib import Path

import numpy as np
import pytest

from services.foundation.scenario import load_scenario, scenario_path
from services.runner.analysis import consistency_track, max_abs_lateral, region_reach
from services.runner.experiments import relabelled, scenario_toml
from services.runner.figures import GridSnapshot
from services.runner.record import ObjectRow, RunRecord
from tests.runner.rows import truth_row

BOX = (2.0, 1.0, 0.0, 0.5, 0.5)


def record(drawer_xy: tuple[float, float] = (2.0, 1.0)) -> RunRecord:
    rec = RunRecord(robot_radius=0.25, goal=(4.0, 0.0))
    box = (drawer_xy[0], drawer_xy[1], 0.0, 0.5, 0.5)
    for k in range(5):
        boxes = {"drawer": box, "wall": (0, 3, 0, 10, 0.1)}
        rec.truth.append(truth_row(float(k), k, 0.0, x=0.5 * k, y=0.1 * k, boxes=boxes))
        rec.objects.append(
            ObjectRow(
                t=float(k),
                id=4 if k < 3 else 9,
                class_name="drawer_wheeled",
                stationarity=0,
                consistency=[0.67, 0.5, 0.3, 0.67, 0.7][k],
                x=box[0] + 0.02,
                y=box[1],
            )
        )
        rec.objects.append(
            ObjectRow(
                t=float(k), id=1, class_name="wall", stationarity=1, consistency=0.9, x=0.0, y=3.0
            )
        )
    return rec


def box_grid(reach_unsafe: float, reach_cautious: float, oid: int) -> GridSnapshot:
    """A grid whose h is an exact box distance field: h < 0 within reach_unsafe of the
    drawer's surface, h < cutoff within reach_cautious."""
    res = 0.05
    ys, xs = np.mgrid[-1.0 : 3.0 + 1e-9 : res, 0.0 : 4.0 + 1e-9 : res]
    qx = np.abs(xs - 2.0) - 0.25
    qy = np.abs(ys - 1.0) - 0.25
    d = np.hypot(np.maximum(qx, 0), np.maximum(qy, 0)) + np.minimum(np.maximum(qx, qy), 0)
    slope = 1.8 / (reach_cautious - reach_unsafe)
    h = np.minimum(slope * (d - reach_unsafe), 1.8).astype(np.float32)
    obj = np.where(h < 1.8, oid, -1).astype(np.int32)
    return GridSnapshot(
        t=1.0,
        origin=(0.0, -1.0),
        resolution=res,
        h=h,
        cutoff=1.8,
        mode="semantic",
        object_id=obj,
        consistency={oid: 0.5},
    )


def test_region_reach_measures_from_the_true_footprint() -> None:
    r = region_reach(record(), box_grid(0.65, 1.4, oid=4), "drawer")
    assert r is not None and r.consistency == 0.5
    assert r.unsafe == pytest.approx(0.65, abs=0.05)
    assert r.cautious == pytest.approx(1.4, abs=0.05)


def test_region_reach_needs_the_right_mapped_object() -> None:
    assert region_reach(record(), box_grid(0.65, 1.4, oid=99), "drawer") is None
    assert (
        region_reach(record(drawer_xy=(3.5, 1.0)), box_grid(0.65, 1.4, oid=4), "drawer") is not None
    )  # the mapped object follows the truth


def test_consistency_track_follows_re_creation() -> None:
    track = consistency_track(record(), "drawer")
    assert [oid for _, oid, _ in track] == [4, 4, 4, 9, 9]
    assert [ev for _, _, ev in track] == [0.67, 0.5, 0.3, 0.67, 0.7]
    assert max_abs_lateral(record(), 0.9, 1.6) == pytest.approx(0.3)


def test_relabelled_scenario_round_trips(tmp_path: Path) -> None:
    path = relabelled("corridor", "drawer", "drawer_wheeled", tmp_path)
    original = load_scenario("corridor")
    changed = load_scenario(path)
    assert [o.class_name for o in changed.objects if o.name == "drawer"] == ["drawer_wheeled"]
    assert [o.name for o in changed.objects] == [o.name for o in original.objects]
    assert changed.goal == original.goal and changed.robot == original.robot
    data = tomllib.loads(scenario_path("scene_change").read_text())
    assert tomllib.loads(scenario_toml(data)) == data
