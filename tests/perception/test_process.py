"""``python -m services.perception`` as a real process on a zenoh router."""

from __future__ import annotations

from schemas.keys import OBSERVATIONS, POSE, SIM_FRAME
from schemas.messages import Pose
from services.bus import Bus
from services.simulator.node import frame_message
from tests.conftest import Procs
from tests.perception.perception_sim import corridor_frames
from tests.util import wait_for


def test_the_service_answers_frames_with_poses_and_observations(
    router: str, test_bus: Bus, procs: Procs
) -> None:
    ((rendered, o),) = corridor_frames(1)
    frame = frame_message(rendered, Pose(x=o.x, y=o.y, theta=o.theta), 0)
    poses = test_bus.queue(POSE)
    obs = test_bus.queue(OBSERVATIONS)
    pub = test_bus.publisher(SIM_FRAME)
    view = test_bus.liveliness()
    procs.service("perception", router, "segmenter=color")
    wait_for(lambda: view.is_alive("perception"), 30.0, "perception's liveliness token")
    # subscriptions propagate asynchronously: resend until the first pose comes back
    pose = wait_for(lambda: pub.put(frame) and poses.take(), 20.0, "a pose")
    assert pose.frame_seq == 0 and pose.source == "perception"
    o_msg = wait_for(obs.take, 10.0, "observations")
    assert o_msg.frame_seq == 0 and o_msg.segments
    assert all(s.class_name == "wall" for s in o_msg.segments)
