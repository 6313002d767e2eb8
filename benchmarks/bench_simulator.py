"""Simulator core speed: frame render time per renderer and resolution, and step time.

Run: ``python -m benchmarks.bench_simulator [--frames N] [--scenario NAME]``. For each
renderer (TinyRenderer, and the EGL plugin where it loads) and each resolution
(320x240, 640x480) a world of the scenario is built and the robot drives forward while
``SimWorld.render()`` is timed (RGB + linearised noisy depth + instance mask: the whole
frame the node publishes, without encoding). One row per case: median and 90th
percentile in ms, and the median relative to TinyRenderer at the same resolution. A last
row times ``SimWorld.step()`` (integration, contact, events, odometry) on its own.
Target: 320x240 frame under 20 ms.
"""

from __future__ import annotations

import argparse
import time
from typing import Literal

from benchmarks.common import Column, Table, median, percentile
from services.foundation.scenario import load_scenario
from services.simulator.config import CameraSettings, SimulatorSettings
from services.simulator.world import SimWorld

RESOLUTIONS = [(320, 240), (640, 480)]
WARMUP = 3  # frames not timed (first-frame set-up in the renderer)


def time_render(
    scenario: str, renderer: Literal["tiny", "egl"], width: int, height: int, frames: int
) -> tuple[str, list[float]]:
    """The renderer actually used and the render times (ms) of ``frames`` frames."""
    settings = SimulatorSettings(
        renderer=renderer,
        camera=CameraSettings(width=width, height=height),
    )
    times: list[float] = []
    with SimWorld(load_scenario(scenario), settings) as world:
        for k in range(frames + WARMUP):
            world.step((0.3, 0.05, 0.1))
            t0 = time.perf_counter()
            world.render()
            if k >= WARMUP:
                times.append(1e3 * (time.perf_counter() - t0))
        return world.renderer_used, times


def time_step(scenario: str, steps: int) -> list[float]:
    """Step times (ms) of ``steps`` steps."""
    times: list[float] = []
    with SimWorld(load_scenario(scenario), SimulatorSettings()) as world:
        for _ in range(steps):
            t0 = time.perf_counter()
            world.step((0.3, 0.05, 0.1))
            times.append(1e3 * (time.perf_counter() - t0))
    return times


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--frames", type=int, default=60, help="timed frames per case")
    parser.add_argument("--scenario", default="corridor", help="shipped name or path")
    args = parser.parse_args()

    print(f"scenario {args.scenario}, {args.frames} frames per case, median / p90 in ms")
    table = Table(
        [
            Column("case", 28, align="<"),
            Column("median", 8, ".2f"),
            Column("p90", 8, ".2f"),
            Column("vs tiny", 8, ".2f"),
        ]
    )
    for width, height in RESOLUTIONS:
        tiny_median = None
        for renderer in ("tiny", "egl"):
            used, times = time_render(args.scenario, renderer, width, height, args.frames)
            if used != renderer:
                table.span(renderer + f" {width}x{height}", "(plugin did not load)")
                continue
            med = median(times)
            tiny_median = med if renderer == "tiny" else tiny_median
            ratio = med / tiny_median if tiny_median else float("nan")
            table.row(f"render {renderer} {width}x{height}", med, percentile(times, 90), ratio)
    steps = time_step(args.scenario, 20 * args.frames)
    print(f"{'step (no render)':<28} {median(steps):8.3f} {percentile(steps, 90):8.3f} {'':>8}")


if __name__ == "__main__":
    main()
