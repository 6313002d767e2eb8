"""The perception node on a fake bus: one pose per frame, observations, bad input, settings."""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import pytest

from schemas.keys import OBSERVATIONS, POSE, SIM_FRAME
from schemas.messages import (
    Frame,
    InstanceInfo,
    Observations,
    Pose,
    PoseEstimate,
)
from services.perception.config import PerceptionSettings
from services.perception.node import PerceptionNode
from services.simulator.node import frame_message
from tests.node_harness import NodeHarness
from tests.perception.perception_sim import corridor_frames
from tests.util import wait_for


@pytest.fixture(scope="module")
def frames() -> list[Frame]:
    """Eight wire frames of the corridor, 160x120."""
    return [
        frame_message(frame, Pose(x=o.x, y=o.y, theta=o.theta), k)
        for k, (frame, o) in enumerate(corridor_frames(8))
    ]


class Harness(NodeHarness[PerceptionNode]):
    """The perception node on a fake hub; the peer ``test`` plays the simulator."""

    def __init__(self) -> None:
        super().__init__("perception", lambda bus: PerceptionNode(bus, PerceptionSettings()))
        test = self.peer("test")
        self.poses = test.queue(POSE, maxlen=100)
        self.obs = test.queue(OBSERVATIONS, maxlen=100)
        self.sent = 0

    def send(self, frame: Frame) -> PoseEstimate:
        """Publish a frame and wait for its pose."""
        self.publish("test", SIM_FRAME, frame)
        self.sent += 1
        pose = wait_for(self.poses.take, 20.0, f"pose {self.sent}")
        return pose

    def observations(self, n: int, what: str) -> list[Observations]:
        """Wait until exactly ``n`` Observations/1 are queued; returns (drains) them."""

        def all_queued() -> list[Observations] | None:
            return self.obs.drain() if len(self.obs) == n else None

        return wait_for(all_queued, 10.0, what)


@pytest.fixture
def harness() -> Iterator[Harness]:
    with Harness() as h:
        yield h


def test_each_frame_gives_a_pose_and_observations_with_its_frame_seq(
    harness: Harness, frames: list[Frame]
) -> None:
    poses = [harness.send(f) for f in frames]
    assert [p.frame_seq for p in poses] == [f.frame_seq for f in frames]
    assert [p.stamp for p in poses] == [f.stamp for f in frames]
    assert poses[0].localisation == "odometry"  # nothing mapped yet
    assert all(p.localisation == "registered" for p in poses[1:])
    obs = harness.observations(len(frames), "obs")
    assert [o.frame_seq for o in obs] == [f.frame_seq for f in frames]
    o, p, f = obs[-1], poses[-1], frames[-1]
    assert (o.pose.x, o.pose.y, o.pose.theta) == (p.x, p.y, p.theta)
    T = np.eye(4)
    T[:2, :2] = [[np.cos(p.theta), -np.sin(p.theta)], [np.sin(p.theta), np.cos(p.theta)]]
    T[:2, 3] = [p.x, p.y]
    np.testing.assert_allclose(o.camera.T_world_camera, T @ f.camera.T_base_camera, atol=1e-9)
    assert o.depth.shape == f.depth.shape and (o.depth <= 3.0).all()
    assert o.segments and all(len(s.points) >= 10 for s in o.segments)
    for s in o.segments:
        np.testing.assert_allclose(s.centroid, s.points.mean(axis=0), atol=1e-4)
    counters = harness.bus.status.counters()
    assert counters["frames"] == len(frames)
    assert counters["localisation.registered"] == len(frames) - 1


def test_bad_frames_still_give_poses_and_are_counted(harness: Harness, frames: list[Frame]) -> None:
    for f in frames[:3]:
        harness.send(f)
    harness.hub.put("semnav/sim/frame", b"\x93not a frame")  # rejected by the bus
    zero = frames[3].model_copy(update={"depth": np.zeros_like(frames[3].depth)})
    p_zero = harness.send(zero)
    names = [
        InstanceInfo(instance_id=i.instance_id, class_name="sofa") for i in frames[4].instances
    ]
    p_unknown = harness.send(frames[4].model_copy(update={"instances": names}))
    p_good = harness.send(frames[5])
    assert (p_zero.frame_seq, p_unknown.frame_seq, p_good.frame_seq) == (3, 4, 5)
    assert p_zero.localisation == "odometry" and p_unknown.localisation == "odometry"
    assert p_good.localisation == "registered"
    c = harness.bus.status.counters()
    assert c["rejected.sim/frame"] == 1
    assert c["issue.no_valid_depth"] == 1 and c["issue.unknown_class"] == 1
    assert c["reason.too_few_points"] == 2
    assert c.get("errors", 0) == 0
    obs = harness.observations(6, "observations")
    assert [o.frame_seq for o in obs] == [0, 1, 2, 3, 4, 5]
    assert obs[3].segments == [] and obs[4].segments == []


def test_live_settings_apply_all_or_nothing(harness: Harness, frames: list[Frame]) -> None:
    harness.send(frames[0])
    harness.update({"segmenter": "color", "voxel_size": 0.1})
    harness.send(frames[1])
    assert harness.node.settings.segmenter == "color"
    assert harness.node.core.segmenter.name == "color"
    harness.update({"voxel_size": 0.2, "depth_cutoff": -1.0})
    p = harness.send(frames[2])
    assert p.localisation == "registered"  # the map survived the first update
    c = harness.bus.status.counters()
    assert c["settings_applied"] == 1 and c["settings_rejected"] == 1
    assert harness.node.settings.voxel_size == 0.1


def test_live_settings_are_strict_and_a_refusal_names_the_field(
    harness: Harness, frames: list[Frame]
) -> None:
    """The one strict live path: a string is not a float (perception's old lenient path
    coerced "0.2" to 0.2); the refusal is counted and its reason names the field."""
    harness.send(frames[0])
    harness.update({"voxel_size": "0.2"})
    harness.send(frames[1])
    assert harness.counter("settings_rejected") == 1 and harness.counter("settings_applied") == 0
    assert harness.node.settings.voxel_size == PerceptionSettings().voxel_size
    assert "voxel_size" in (harness.bus.status.last_error or "")
