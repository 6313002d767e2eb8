"""Perception core: time per frame, and localisation error against odometry.

Run: ``python -m benchmarks.bench_perception [--frames N] [--steps N] [--seeds N]``.

Table 1 (speed): frames of ``scene_change`` are rendered first (not timed), then
``Perception.process`` runs on them in order and is timed per frame: back-projection,
segmentation, ICP against the static map, map update and the segments' voxels, i.e.
everything between a decoded Frame and the messages to publish. One row per resolution
and segmenter; median and 90th percentile in ms. Target: under 15 ms at 320x240.

Table 2 (accuracy): the robot drives a fixed command sequence (forward 0.4 m/s, weaving
sideways and in heading) through ``corridor`` and ``scene_change`` at 320x240 with
odometry drift well above the simulator's default; position RMSE against ground truth
of raw odometry, of the published pose (likely-static points only, the paper's rule),
of the all-points ablation, and with the colour segmenter; averaged over seeds. The
last column is the fraction of frames whose registration was accepted (static points).
A third row, ``pushed_cart`` (tests/perception: a wide wheeled drawer ahead that is
pushed away slowly), shows what the all-points ablation costs when a likely-dynamic
object dominates the view.
"""

from __future__ import annotations

import argparse
import math
import sys
import time

import numpy as np

from benchmarks.common import Column, Table, median, percentile
from services.foundation.camera import PinholeCamera
from services.foundation.scenario import Scenario, load_scenario
from services.foundation.se2 import Pose2
from services.perception.config import PerceptionSettings
from services.perception.core import FrameInput, Perception
from services.simulator.config import CameraSettings, OdometrySettings, SimulatorSettings
from services.simulator.world import RenderedFrame, SimWorld
from tests.perception.perception_sim import pushed_cart_scenario

RESOLUTIONS = [(320, 240), (640, 480)]
DRIFT = OdometrySettings(
    trans_mult_sigma=0.1, rot_mult_sigma=0.1, trans_add_sigma=0.01, rot_add_sigma=0.02
)
WARMUP = 3  # frames not timed


def command(k: int, dt: float = 0.2) -> tuple[float, float, float]:
    """Forward at 0.4 m/s, weaving sideways (0.15 m/s) and in heading (0.3 rad/s)."""
    t = k * dt
    return (0.4, 0.15 * math.sin(0.5 * t), 0.3 * math.sin(0.7 * t))


def frame_input(frame: RenderedFrame, odometry: Pose2, masks: bool) -> FrameInput:
    i = frame.intrinsics
    return FrameInput(
        stamp=frame.time,
        odometry=odometry,
        camera=PinholeCamera(i.width, i.height, i.fx, i.fy, i.cx, i.cy, frame.T_base_camera),
        depth=frame.depth,
        rgb=frame.rgb,
        instance=frame.instance if masks else None,
        instances={x.instance_id: x.class_name for x in frame.instances} if masks else {},
    )


def scene(name: str) -> Scenario:
    """A shipped scenario, or the tests' ``pushed_cart`` variant of scene_change."""
    return pushed_cart_scenario() if name == "pushed_cart" else load_scenario(name)


def colour_settings(name: str) -> PerceptionSettings:
    """The colour segmenter with the scene's object colours, as ``semnav run`` passes them."""
    table = scene(name).service_settings()["perception"].get("color.table", [])
    return PerceptionSettings.model_validate({"segmenter": "color", "color": {"table": table}})


def record(
    scenario: str, width: int, height: int, steps: int, seed: int
) -> tuple[list[RenderedFrame], list[Pose2], list[Pose2]]:
    """Frames, odometry and true poses of a drive."""
    settings = SimulatorSettings(
        camera=CameraSettings(width=width, height=height), odometry=DRIFT, seed=seed
    )
    frames, odom, truth = [], [], []
    with SimWorld(scene(scenario), settings) as world:
        for k in range(steps):
            frames.append(world.render())
            o, t = world.odometry(), world.truth().robot
            odom.append(Pose2(o.x, o.y, o.theta))
            truth.append(Pose2(t.x, t.y, t.theta))
            world.step(command(k))
    return frames, odom, truth


def time_frames(frames: list[RenderedFrame], odom: list[Pose2], segmenter: str) -> list[float]:
    core = Perception(PerceptionSettings.model_validate({"segmenter": segmenter}))
    masks = segmenter == "ground_truth"
    inputs = [frame_input(f, o, masks) for f, o in zip(frames, odom, strict=True)]
    times = []
    for k, fi in enumerate(inputs):
        t0 = time.perf_counter()
        core.process(fi)
        if k >= WARMUP:
            times.append(1e3 * (time.perf_counter() - t0))
    return times


def run_errors(
    frames: list[RenderedFrame],
    odom: list[Pose2],
    truth: list[Pose2],
    settings: PerceptionSettings,
) -> tuple[float, float]:
    """(position RMSE of the published pose, accepted fraction)."""
    core = Perception(settings)
    masks = settings.segmenter == "ground_truth"
    err, ok = [], 0
    for f, o, t in zip(frames, odom, truth, strict=True):
        r = core.process(frame_input(f, o, masks))
        err.append(math.hypot(r.pose.x - t.x, r.pose.y - t.y))
        ok += r.localisation == "registered"
    return float(np.sqrt(np.mean(np.square(err)))), ok / len(frames)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=60, help="timed frames per case")
    ap.add_argument("--steps", type=int, default=100, help="frames per accuracy run")
    ap.add_argument("--seeds", type=int, default=3, help="seeds per accuracy row")
    ap.add_argument("--speed-only", action="store_true", help="table 1 only")
    args = ap.parse_args()

    print("perception time per frame (scene_change, drift on; segmentation + localisation)")
    speed = Table(
        [
            Column("resolution", 10),
            Column("segmenter", 12),
            Column("median ms", 10, ".2f"),
            Column("p90 ms", 8, ".2f"),
        ]
    )
    for w, h in RESOLUTIONS:
        frames, odom, _ = record("scene_change", w, h, args.frames + WARMUP, seed=0)
        for seg in ("ground_truth", "color"):
            t = time_frames(frames, odom, seg)
            speed.row(f"{w}x{h}", seg, median(t), percentile(t, 90))
    if args.speed_only:
        return 0

    print()
    print(
        f"localisation RMSE vs ground truth (m), 320x240, {args.steps} frames, "
        f"mean of {args.seeds} seeds"
    )
    accuracy = Table(
        [
            Column("scenario", 13),
            *(Column(x, 9, ".4f") for x in ("odometry", "static", "all pts", "colour")),
            Column("accepted", 9, ".2f"),
        ]
    )
    for scenario in ("corridor", "scene_change", "pushed_cart"):
        rows = []
        for seed in range(1, args.seeds + 1):
            frames, odom, truth = record(scenario, 320, 240, args.steps, seed)
            o_err = [math.hypot(o.x - t.x, o.y - t.y) for o, t in zip(odom, truth, strict=True)]
            static, accepted = run_errors(frames, odom, truth, PerceptionSettings())
            every, _ = run_errors(frames, odom, truth, PerceptionSettings(use_all_points=True))
            colour, _ = run_errors(frames, odom, truth, colour_settings(scenario))
            rows.append(
                [float(np.sqrt(np.mean(np.square(o_err)))), static, every, colour, accepted]
            )
        accuracy.row(scenario, *(float(v) for v in np.mean(rows, axis=0)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
