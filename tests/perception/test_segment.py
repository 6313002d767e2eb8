"""Segmenters: the colour segmenter tells adjacent drawers apart; ground-truth labels."""

from __future__ import annotations

from typing import Any

import numpy as np

from services.perception.config import PerceptionSettings
from services.perception.core import Perception
from services.perception.geometry import Pose2
from services.perception.segment import (
    GroundTruthSegmenter,
    Labels,
    SegmenterInput,
    build_segments,
)
from services.simulator.config import SimulatorSettings
from services.simulator.scenario import parse_scenario
from services.simulator.world import RenderedFrame, SimWorld
from tests.perception.perception_sim import SMALL, frame_input

RED = [0.85, 0.20, 0.15]
BLUE = [0.15, 0.35, 0.85]


def render(objects: list[dict[str, Any]]) -> RenderedFrame:
    scene = parse_scenario({
        "name": "t", "robot": {"start": [0.0, 0.0, 0.0]}, "goal": {"position": [50.0, 0.0]},
        "objects": objects,
    })
    with SimWorld(scene, SimulatorSettings(camera=SMALL)) as world:
        return world.render()


def drawer(name: str, cls: str, x: float, y: float, color: list[float]) -> dict[str, Any]:
    return {"name": name, "class": cls, "size": [0.5, 0.5, 0.75], "position": [x, y],
            "color": color}


def colour_observation(frame: RenderedFrame) -> Any:
    core = Perception(PerceptionSettings(segmenter="color"))
    r = core.process(frame_input(frame, Pose2(0.0, 0.0, 0.0), masks=False))
    assert r.observation is not None
    return r.observation


def test_colour_segmenter_separates_two_adjacent_drawers_of_different_colours() -> None:
    # side by side, touching, front faces coplanar at x = 1.75: depth cannot split them
    f = render([drawer("wheeled", "drawer_wheeled", 2.0, 0.25, RED),
                drawer("static", "drawer_static", 2.0, -0.25, BLUE)])
    obs = colour_observation(f)
    assert sorted(s.class_name for s in obs.segments) == ["drawer_static", "drawer_wheeled"]
    for seg in obs.segments:
        truth = f.instance == (0 if seg.class_name == "drawer_wheeled" else 1)
        mine = obs.instance == seg.instance_id
        purity = (mine & truth).sum() / mine.sum()
        coverage = (mine & truth).sum() / truth.sum()
        assert purity > 0.99 and coverage > 0.9, (seg.class_name, purity, coverage)
        y = 0.25 if seg.class_name == "drawer_wheeled" else -0.25
        np.testing.assert_allclose(seg.centroid[:2], [1.75, y], atol=0.04)
        assert seg.stationarity == (0 if seg.class_name == "drawer_wheeled" else 1)


def test_colour_segmenter_splits_one_colour_at_a_depth_jump() -> None:
    # two blue drawers, the far one partly behind the near one in the image
    f = render([drawer("near", "drawer_static", 1.5, 0.2, BLUE),
                drawer("far", "drawer_static", 2.6, -0.2, BLUE)])
    obs = colour_observation(f)
    assert [s.class_name for s in obs.segments] == ["drawer_static", "drawer_static"]
    xs = sorted(float(s.centroid[0]) for s in obs.segments)
    np.testing.assert_allclose(xs, [1.25, 2.35], atol=0.05)


def test_colour_segmenter_never_labels_the_floor() -> None:
    f = render([drawer("static", "drawer_static", 2.0, 0.0, BLUE)])
    obs = colour_observation(f)
    floor = (f.instance < 0) & (f.depth > 0)
    assert floor.sum() > 5000
    assert (obs.instance[floor] >= 0).sum() == 0
    assert len(obs.segments) == 1


def _input(instance: np.ndarray) -> SegmenterInput:
    h, w = instance.shape
    return SegmenterInput(rgb=None, depth=np.ones((h, w), np.float32),
                          valid=np.ones((h, w), bool),
                          points_base=np.zeros((h, w, 3), np.float32), instance=instance,
                          instances={0: "wall", 1: "sofa"})


def test_ground_truth_segmenter_drops_unknown_and_unlisted_instances() -> None:
    mask = np.array([[0, 0, 1, 1], [2, 2, -1, -1]], dtype=np.int32)
    labels = GroundTruthSegmenter().label(_input(mask))
    assert labels.classes == {0: "wall"}
    assert labels.label.tolist() == [[0, 0, -1, -1], [-1, -1, -1, -1]]
    assert set(labels.issues) == {"unknown_class:sofa", "unlisted_instance"}


def test_build_segments_voxels_centroid_stationarity_and_min_points() -> None:
    label = np.array([[0, 0, 0, 1]], dtype=np.int32)
    pts = np.array([[[0.0, 0.0, 0.0], [0.2, 0.0, 0.0], [0.4, 0.0, 0.0], [1.0, 1.0, 1.0]]],
                   dtype=np.float32)
    labels = Labels(label, {0: "wall", 1: "cart"})
    segs, out = build_segments(labels, pts, np.ones((1, 4), bool), 0.05, min_points=2)
    assert [(s.instance_id, s.class_name, s.stationarity, len(s.points)) for s in segs] == [
        (0, "wall", 1, 3)
    ]
    np.testing.assert_allclose(segs[0].centroid, [0.2, 0.0, 0.0], atol=1e-6)
    assert out.tolist() == [[0, 0, 0, -1]]  # the cart (1 point) was dropped
    T = np.eye(4)
    T[:3, 3] = [1.0, 2.0, 0.0]
    segs, _ = build_segments(labels, pts, np.ones((1, 4), bool), 0.05, 1, T)
    np.testing.assert_allclose(segs[0].centroid, [1.2, 2.0, 0.0], atol=1e-6)
    assert segs[1].stationarity == 0
