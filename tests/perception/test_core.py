"""The perception core on bad input: it says why, falls back to odometry, and goes on."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from services.foundation.se2 import Pose2
from services.perception.config import PerceptionSettings
from services.perception.core import FrameInput, Perception
from services.perception.errors import FrameError
from tests.perception.perception_sim import corridor_frames, frame_input


@pytest.fixture(scope="module")
def frames() -> list[FrameInput]:
    """Six real frames of the corridor (true odometry), 160x120."""
    return [frame_input(frame, o) for frame, o in corridor_frames(6)]


def warmed(frames: list[FrameInput]) -> Perception:
    """A core that has mapped the first five frames."""
    core = Perception(PerceptionSettings())
    for f in frames[:5]:
        core.process(f)
    return core


def test_good_frames_register(frames: list[FrameInput]) -> None:
    core = warmed(frames)
    r = core.process(frames[5])
    assert r.localisation == "registered" and r.issues == ()
    assert r.observation is not None and len(r.observation.segments) >= 1


def test_an_unregistered_frame_only_extends_the_static_map(frames: list[FrameInput]) -> None:
    o = frames[5].odometry
    off = dataclasses.replace(frames[5], odometry=Pose2(o.x, o.y + 0.1, o.theta + 0.3))
    default = PerceptionSettings().static_map

    def run(margin: float) -> tuple[int, int, int]:
        """(mapped cells that moved, cells added within the margin, cells added)."""
        core = Perception(
            PerceptionSettings.model_validate({"static_map": {"unregistered_margin": margin}})
        )
        for f in frames[:5]:
            core.process(f)
        before = core.static_map.points.copy()
        r = core.process(off)
        assert r.localisation == "odometry", r.reason  # 0.3 rad off: beyond the gates
        mapped = core.static_map.points
        kept = (mapped[:, None, :] == before[None, :, :]).all(axis=2)
        gap = np.hypot(*(mapped[:, None, :] - before[None, :, :]).transpose(2, 0, 1)).min(axis=1)
        added = ~kept.any(axis=1)
        near = added & (gap < default.unregistered_margin - default.cell_size)
        return int((~kept.any(axis=0)).sum()), int(near.sum()), int(added.sum())

    moved, near, added = run(default.unregistered_margin)
    assert moved == 0 and near == 0  # no mapped cell moved, nothing added near the map
    assert added > 0  # but the unseen space the frame saw was added
    # without the margin the wrong pose blurs the map: cells move and doubles appear
    moved, near, added = run(1e-3)
    assert moved > 0 and near > 10


def test_all_zero_depth_falls_back_with_an_empty_observation(frames: list[FrameInput]) -> None:
    core = warmed(frames)
    f = dataclasses.replace(frames[5], depth=np.zeros_like(frames[5].depth))
    r = core.process(f)
    assert r.localisation == "odometry" and r.reason == "too_few_points"
    assert "no_valid_depth" in r.issues
    assert r.observation is not None and r.observation.segments == []
    assert not r.observation.depth.any() and (r.observation.instance == -1).all()
    assert r.pose == core.correction @ f.odometry


def test_nan_depth_is_no_return(frames: list[FrameInput]) -> None:
    core = warmed(frames)
    assert frames[5].depth is not None
    depth = frames[5].depth.copy()
    depth[::2] = np.nan  # every other row
    r = core.process(dataclasses.replace(frames[5], depth=depth))
    assert "nan_depth" in r.issues and r.localisation == "registered"
    assert r.observation is not None and np.isfinite(r.observation.depth).all()
    assert (r.observation.depth[::2] == 0).all()
    all_nan = np.full_like(depth, np.nan)
    r = core.process(dataclasses.replace(frames[5], depth=all_nan))
    assert {"nan_depth", "no_valid_depth"} <= set(r.issues) and r.localisation == "odometry"


def test_unknown_classes_are_dropped_and_reported(frames: list[FrameInput]) -> None:
    f = frames[5]
    good = warmed(frames).process(f).observation
    assert good is not None
    seen = good.segments[0].instance_id  # a segment of a known class
    instances = dict(f.instances)
    instances[seen] = "sofa"
    r = warmed(frames).process(dataclasses.replace(f, instances=instances))
    assert "unknown_class:sofa" in r.issues
    assert r.observation is not None
    assert seen not in {s.instance_id for s in r.observation.segments}
    assert not (r.observation.instance == seen).any()


def test_missing_camera_and_bad_shapes_give_the_odometry_pose(frames: list[FrameInput]) -> None:
    core = warmed(frames)
    f = frames[5]
    r = core.process(dataclasses.replace(f, camera=None))
    assert (r.reason, r.localisation, r.observation) == ("no_camera", "odometry", None)
    assert r.pose == core.correction @ f.odometry
    r = core.process(dataclasses.replace(f, depth=np.zeros((3, 4), np.float32)))
    assert (r.reason, r.observation) == ("bad_depth", None)
    assert f.depth is not None
    r = core.process(
        dataclasses.replace(
            f, rgb=np.zeros((3, 4, 3), np.uint8), instance=np.zeros((2, 2), np.int32)
        )
    )
    assert {"bad_shape:rgb", "bad_shape:instance", "no_mask"} <= set(r.issues)
    r = core.process(f)  # and it goes on
    assert r.localisation == "registered"


def test_non_finite_odometry_raises_a_frame_error(frames: list[FrameInput]) -> None:
    core = warmed(frames)
    with pytest.raises(FrameError, match="odometry"):
        core.process(dataclasses.replace(frames[5], odometry=Pose2(math.nan, 0.0, 0.0)))


def test_time_going_backwards_resets_map_and_correction(frames: list[FrameInput]) -> None:
    core = warmed(frames)
    core.correction = Pose2(0.1, 0.0, 0.0)
    r = core.process(frames[0])
    assert "time_reversed" in r.issues and r.reason == "map_empty"
    assert r.pose == frames[0].odometry
