"""Segmenters: the colour segmenter tells adjacent drawers apart; ground-truth labels."""

from __future__ import annotations

from typing import Any

import numpy as np

from services.foundation.scenario import Scenario, parse_scenario
from services.foundation.se2 import Pose2
from services.perception.config import PerceptionSettings
from services.perception.core import Perception
from services.perception.segment import (
    GroundTruthSegmenter,
    Labels,
    SegmenterInput,
    build_segments,
)
from services.runtime import build_settings, toml_value
from services.simulator.config import SimulatorSettings
from services.simulator.world import RenderedFrame, SimWorld
from tests.perception.perception_sim import SMALL, frame_input

RED = [0.85, 0.20, 0.15]
BLUE = [0.15, 0.35, 0.85]


def render(objects: list[dict[str, Any]]) -> RenderedFrame:
    with SimWorld(scene_of(objects), SimulatorSettings(camera=SMALL)) as world:
        return world.render()


def scene_of(objects: list[dict[str, Any]]) -> Scenario:
    return parse_scenario(
        {
            "name": "t",
            "robot": {"start": [0.0, 0.0, 0.0]},
            "goal": {"position": [50.0, 0.0]},
            "objects": objects,
        }
    )


def drawer(name: str, cls: str, x: float, y: float, color: list[float]) -> dict[str, Any]:
    return {
        "name": name,
        "class": cls,
        "size": [0.5, 0.5, 0.75],
        "position": [x, y],
        "color": color,
    }


def colour_observation(frame: RenderedFrame, scene: Scenario | None = None) -> Any:
    """The colour segmenter's observation of ``frame``, with the colour references of
    ``scene``'s objects as ``semnav run`` passes them (None: the class table's only)."""
    values = {} if scene is None else scene.service_settings()["perception"]
    core = Perception(
        build_settings(
            PerceptionSettings,
            None,
            ["segmenter=color", *(f"{k}={toml_value(v)}" for k, v in values.items())],
        )
    )
    r = core.process(frame_input(frame, Pose2(0.0, 0.0, 0.0), masks=False))
    assert r.observation is not None
    return r.observation


def seen(*objects: dict[str, Any]) -> tuple[RenderedFrame, Any]:
    """A scene of ``objects`` rendered from the start, and the colour segmenter's
    observation of that frame with the scene's own colours."""
    frame = render(list(objects))
    return frame, colour_observation(frame, scene_of(list(objects)))


def test_colour_segmenter_separates_two_adjacent_drawers_of_different_colours() -> None:
    # side by side, touching, front faces coplanar at x = 1.75: depth cannot split them
    f, obs = seen(
        drawer("wheeled", "drawer_wheeled", 2.0, 0.25, RED),
        drawer("static", "drawer_static", 2.0, -0.25, BLUE),
    )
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


def test_an_unseen_scenes_custom_colours_come_from_its_own_data() -> None:
    # a purple wheeled drawer: no class table colour is near it, so without the scene's
    # colours it stays unclassified; with them (as `semnav run` passes them) it is found
    purple = [0.55, 0.15, 0.75]
    objects = [drawer("odd", "drawer_wheeled", 2.0, 0.0, purple)]
    f = render(objects)
    assert colour_observation(f).segments == []
    (seg,) = colour_observation(f, scene_of(objects)).segments
    assert seg.class_name == "drawer_wheeled" and seg.stationarity == 0


def test_colour_segmenter_splits_one_colour_at_a_depth_jump() -> None:
    # two blue drawers, the far one partly behind the near one in the image
    _, obs = seen(
        drawer("near", "drawer_static", 1.5, 0.2, BLUE),
        drawer("far", "drawer_static", 2.6, -0.2, BLUE),
    )
    assert [s.class_name for s in obs.segments] == ["drawer_static", "drawer_static"]
    xs = sorted(float(s.centroid[0]) for s in obs.segments)
    np.testing.assert_allclose(xs, [1.25, 2.35], atol=0.05)


def test_colour_segmenter_never_labels_the_floor() -> None:
    f, obs = seen(drawer("static", "drawer_static", 2.0, 0.0, BLUE))
    floor = (f.instance < 0) & (f.depth > 0)
    assert floor.sum() > 5000
    assert (obs.instance[floor] >= 0).sum() == 0
    assert len(obs.segments) == 1


def _input(instance: np.ndarray) -> SegmenterInput:
    h, w = instance.shape
    return SegmenterInput(
        rgb=None,
        depth=np.ones((h, w), np.float32),
        valid=np.ones((h, w), bool),
        points_base=np.zeros((h, w, 3), np.float32),
        instance=instance,
        instances={0: "wall", 1: "sofa"},
    )


def test_ground_truth_segmenter_drops_unknown_and_unlisted_instances() -> None:
    mask = np.array([[0, 0, 1, 1], [2, 2, -1, -1]], dtype=np.int32)
    labels = GroundTruthSegmenter().label(_input(mask))
    assert labels.classes == {0: "wall"}
    assert labels.label.tolist() == [[0, 0, -1, -1], [-1, -1, -1, -1]]
    assert set(labels.issues) == {"unknown_class:sofa", "unlisted_instance"}


def test_build_segments_voxels_centroid_stationarity_and_min_points() -> None:
    label = np.array([[0, 0, 0, 1]], dtype=np.int32)
    pts = np.array(
        [[[0.0, 0.0, 0.0], [0.2, 0.0, 0.0], [0.4, 0.0, 0.0], [1.0, 1.0, 1.0]]], dtype=np.float32
    )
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


def test_ground_truth_segmenter_finds_every_id_of_a_busy_mask() -> None:
    rng = np.random.default_rng(4)
    for top in (40, 70_000):  # small ids are counted, large ones sorted
        mask = np.repeat(rng.integers(-1, 6, (30, 8)), 5, axis=1).astype(np.int32)
        ids = rng.choice(np.arange(6, top), 12, replace=False)
        mask.flat[rng.choice(mask.size, 12, replace=False)] = ids  # single pixels
        present = np.unique(mask[mask >= 0]).tolist()
        inp = SegmenterInput(
            rgb=None,
            depth=np.ones(mask.shape, np.float32),
            valid=np.ones(mask.shape, bool),
            points_base=np.zeros((*mask.shape, 3), np.float32),
            instance=mask,
            instances={i: "wall" for i in present},
        )
        labels = GroundTruthSegmenter().label(inp)
        assert sorted(labels.classes) == present and labels.issues == ()
        np.testing.assert_array_equal(labels.label, mask)
        assert labels.label.dtype == np.int32


def _segments_reference(
    labels: Labels,
    points: np.ndarray,
    mask: np.ndarray,
    size: float,
    min_points: int,
    T: np.ndarray,
) -> tuple[list[tuple[Any, ...]], np.ndarray]:
    """build_segments written plainly: per instance, its pixels, world points, voxel means."""
    out = np.full(mask.shape, -1, np.int32)
    # BLAS may round a row differently by where it sits in the matrix: transform the
    # rows build_segments transforms, all the selected pixels in row-major order
    sel = mask & np.isin(labels.label, list(labels.classes))
    world = np.zeros_like(points)
    world[sel] = points[sel] @ T[:3, :3].astype(np.float32).T + T[:3, 3].astype(np.float32)
    segs = []
    for i in sorted(labels.classes):
        px = mask & (labels.label == i)
        p = world[px]
        voxels: dict[tuple[int, ...], list[list[float]]] = {}
        for q, row in zip(
            np.floor(p / np.float32(size)).astype(int).tolist(), p.tolist(), strict=True
        ):
            voxels.setdefault(tuple(q), []).append(row)
        means = []
        for key in sorted(voxels):
            acc = [0.0, 0.0, 0.0]
            for row in voxels[key]:
                acc = [a + v for a, v in zip(acc, row, strict=True)]
            means.append([a / len(voxels[key]) for a in acc])
        if len(means) < min_points:
            continue
        out[px] = i
        segs.append((i, labels.classes[i], np.array(means, np.float32), int(px.sum())))
    return segs, out


def test_build_segments_equals_the_plain_computation() -> None:
    rng = np.random.default_rng(5)
    h, w = 24, 30
    label = np.repeat(rng.integers(-1, 6, (h, 6)), 5, axis=1).astype(np.int32)
    label[0, :3] = 6  # too few voxels to keep
    points = (rng.uniform(-0.4, 0.4, (h, w, 3)) + label[..., None]).astype(np.float32)
    mask = rng.uniform(size=(h, w)) < 0.8
    classes = {0: "wall", 2: "chair", 3: "drawer_static", 5: "cart", 6: "wall"}  # 1, 4: none
    labels = Labels(label, classes)
    T = np.eye(4)
    c, s = np.cos(0.7), np.sin(0.7)
    T[:2, :2] = [[c, -s], [s, c]]
    T[:3, 3] = [1.5, -2.0, 0.05]
    segs, out = build_segments(labels, points, mask, 0.1, 8, T)
    ref, ref_out = _segments_reference(labels, points, mask, 0.1, 8, T)
    assert [r[0] for r in ref] == [0, 2, 3, 5]
    assert [(x.instance_id, x.class_name, x.n_pixels) for x in segs] == [
        (i, name, n) for i, name, _, n in ref
    ]
    for x, (_, _, means, _) in zip(segs, ref, strict=True):
        np.testing.assert_array_equal(x.points, means)
    np.testing.assert_array_equal(out, ref_out)
    every = Labels(label, {**classes, 1: "chair", 4: "cart"})  # each label a class, all kept
    _, out = build_segments(every, points, mask, 0.1, 1, T)
    np.testing.assert_array_equal(out, _segments_reference(every, points, mask, 0.1, 1, T)[1])
