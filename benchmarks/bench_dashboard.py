"""Dashboard benchmark: CPU use at the stack's rate and grid-to-scene latency.

    python -m benchmarks.bench_dashboard [--seconds S] [--frames N] [--no-browser]

1. Record: the closed loop runs on ``narrow_gap`` in lockstep under the supervisor (its
   run stack file, no dashboard) and an observer keeps the first N frames' messages of
   every stream the dashboard shows (frames, truth, observations, poses, libraries,
   grids, commands, plans): real messages of real size.
2. Replay: a child process runs a zenoh router and publishes the recording at the
   stack's rate (5 Hz, every stream once per frame, cycling), each message freshly
   stamped (seq, wall_time) by its publisher.
3. Measure: this process runs :class:`services.dashboard.node.DashboardNode` on a
   ZenohBus connected to that router, its render loop in a thread, for S s without a
   browser and S s with a headless Chromium page connected (Playwright; viser then
   really serialises and sends the scene). CPU: this process's user + system time
   (``os.times``) per 1 s of wall time (the dashboard, its bus decoding and the viser
   server; the browser and the replay are other processes). Latency: from a grid's
   publication (its ``wall_time``) to the moment the dashboard's heat map, contours
   and region labels for that grid were handed to viser (``DashboardView.on_layer``);
   grids skipped by the heat map's rate limit (``heatmap_rate``, 2 Hz) are counted,
   not timed.
"""

from __future__ import annotations

import argparse
import os
import pickle
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

from benchmarks.common import (
    ROOT,
    Column,
    Table,
    free_port,
    median,
    percentile,
    wait_until,
)
from schemas import encode
from schemas.keys import (
    CBF_GRID,
    CMD_VEL,
    GOAL,
    OBJECTS,
    OBSERVATIONS,
    PLAN,
    POSE,
    SIM_CONTROL,
    SIM_FRAME,
    SIM_TRUTH,
    Topic,
    schema_for,
    status_topic,
)
from schemas.messages import (
    CbfGrid,
    GroundTruth,
    Message,
    SimControl,
)
from schemas.messages import Goal as GoalMsg
from services.bus import BusConfig, open_bus
from services.bus.config import RouterConfig
from services.bus.zenoh_bus import Router
from services.dashboard.config import DashboardSettings
from services.dashboard.node import DashboardNode
from services.foundation.scenario import load_scenario
from services.foundation.stack_process import StackProcess
from services.runner.config import RunSettings
from services.runner.stack import stack_toml
from tests.dashboard.chromium import CHROMIUM, launch

RATE = 5.0  # Hz, the stack's frame rate (simulator dt = 0.2 s)
STREAMS = (SIM_FRAME, SIM_TRUTH, OBSERVATIONS, POSE, OBJECTS, CBF_GRID, CMD_VEL, PLAN)
"""what is recorded and replayed: the streams the dashboard shows that the run's stack
publishes (no planner in it; the goal is the observer's own)"""
QUIET = ("--log-level", "WARNING")


# -- 1. record -------------------------------------------------------------------------
def record(out: Path, frames: int) -> dict[str, list[Message]]:
    """The first ``frames`` frames' messages of every stream of a lockstep narrow_gap run."""
    scenario = load_scenario("narrow_gap")
    router_port, api_port = free_port(), free_port()
    settings = RunSettings(scenario="narrow_gap", out=out, max_time=60.0)
    text = stack_toml(
        settings,
        scenario,
        out,
        router_port,
        api_port,
        {"simulator", "perception", "mapper", "cbf", "controller"},
    )
    (out / "stack.toml").write_text(text)
    sup = StackProcess(out / "stack.toml", out / "stack.log", api_port, args=QUIET)
    bus = None
    try:
        sup.start()
        sup.wait_ready(120.0)
        bus = open_bus("recorder", BusConfig(connect=[f"tcp/127.0.0.1:{router_port}"]))
        queues = {t.suffix: bus.queue(t, maxlen=100_000) for t in STREAMS}
        ctl = bus.latest(status_topic("controller"))
        goal = bus.publisher(GOAL)
        control = bus.publisher(SIM_CONTROL)
        bus.start()
        g = scenario.goal

        def has_goal() -> bool:
            goal.put(GoalMsg(x=g.position[0], y=g.position[1], tolerance=g.tolerance))
            st = ctl.peek()
            return st is not None and st.counters.get("received.goal", 0) > 0

        wait_until(has_goal, 30.0, "the controller's goal")
        control.put(SimControl(action="resume"))
        got: dict[str, list[Message]] = {t.suffix: [] for t in STREAMS}

        def enough() -> bool:
            for k, q in queues.items():
                got[k] += q.drain()
            truths = got["sim/truth"]
            return (
                bool(truths)
                and isinstance(truths[-1], GroundTruth)
                and truths[-1].frame_seq >= frames + 2
            )

        wait_until(enough, 300.0, f"{frames} frames")
        return {k: [m for m in v if m.frame_seq < frames] or v[:1] for k, v in got.items()}
    finally:
        if bus is not None:
            bus.close()
        sup.stop()


# -- 2. replay (child process) ---------------------------------------------------------
def feed(path: Path, endpoint: str) -> None:
    """Router on ``endpoint``; publish the recording at RATE until SIGTERM."""
    rec: dict[str, list[Message]] = pickle.loads(path.read_bytes())
    router = Router(RouterConfig(listen=[endpoint]))
    bus = open_bus("replay", BusConfig(connect=[endpoint]))
    pubs = {k: bus.publisher(Topic(k, schema_for(k))) for k in rec}
    bus.start()
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    i, t0 = 0, time.monotonic()
    while not stop.is_set():
        for k, msgs in rec.items():
            pubs[k].put(msgs[i % len(msgs)])
        i += 1
        stop.wait(max(0.0, t0 + i / RATE - time.monotonic()))
    bus.close()
    router.close()


# -- 3. measure ------------------------------------------------------------------------
def cpu_s() -> float:
    t = os.times()
    return t.user + t.system


def measure(
    node: DashboardNode, seconds: float, latencies: list[float], grids: list[int]
) -> tuple[list[float], list[float], int, int]:
    """CPU fraction per 1 s window, grid latencies (s) and grids seen/drawn in the window."""
    latencies.clear()
    seen0 = node.state.versions.get("cbf/grid", 0)
    drawn0 = len(grids)
    cpu: list[float] = []
    w0, c0 = time.monotonic(), cpu_s()
    end = w0 + seconds
    while time.monotonic() < end:
        time.sleep(1.0)
        w1, c1 = time.monotonic(), cpu_s()
        cpu.append((c1 - c0) / (w1 - w0))
        w0, c0 = w1, c1
    return cpu, list(latencies), node.state.versions.get("cbf/grid", 0) - seen0, len(grids) - drawn0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=20.0, help="each measurement, s")
    ap.add_argument("--frames", type=int, default=40, help="frames recorded and replayed")
    ap.add_argument("--no-browser", action="store_true", help="skip the browser variant")
    ap.add_argument("--feed", type=Path, help=argparse.SUPPRESS)
    ap.add_argument("--listen", help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.feed is not None:
        feed(a.feed, a.listen)
        return

    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.monotonic()
        rec = record(Path(tmp), a.frames)
        print(f"recorded {a.frames} frames of narrow_gap in {time.monotonic() - t0:.1f} s")
        print(f"{'stream':26s} {'messages':>8s} {'median size':>12s}")
        for k, msgs in rec.items():
            sizes = sorted(len(encode(m)) for m in msgs)
            print(f"{k:26s} {len(msgs):8d} {sizes[len(sizes) // 2] / 1e3:9.1f} kB")
        path = Path(tmp) / "recording.pickle"
        path.write_bytes(pickle.dumps(rec))
        endpoint = f"tcp/127.0.0.1:{free_port()}"
        feeder = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "benchmarks.bench_dashboard",
                "--feed",
                str(path),
                "--listen",
                endpoint,
            ],
            start_new_session=True,
            cwd=ROOT,
        )
        bus = None
        node = None
        stop = threading.Event()
        thread = None
        try:
            time.sleep(1.0)  # the child's router binds
            bus = open_bus("dashboard", BusConfig(connect=[endpoint]))
            settings = DashboardSettings(port=free_port())
            node = DashboardNode(bus, settings)
            latencies: list[float] = []
            drawn: list[int] = []

            def on_layer(layer: str, seq: int, t: float) -> None:
                if layer != "heat":
                    return
                grid = node.state.get("cbf/grid", CbfGrid) if node is not None else None
                if grid is not None and grid.seq == seq:
                    latencies.append(t - grid.wall_time)
                    drawn.append(seq)

            node.view.on_layer = on_layer
            bus.start()
            thread = threading.Thread(target=node.run, args=(stop,), daemon=True)
            thread.start()
            wait_until(
                lambda: node is not None and node.state.versions.get("cbf/grid", 0) > 5,
                30.0,
                "grids from the replay",
            )
            rows = [("no browser", *measure(node, a.seconds, latencies, drawn))]
            if not a.no_browser and os.path.exists(CHROMIUM):
                from playwright.sync_api import sync_playwright

                with sync_playwright() as pw:
                    browser = launch(pw)
                    page = browser.new_page(viewport={"width": 1280, "height": 800})
                    page.goto(f"http://127.0.0.1:{settings.port}")
                    page.get_by_text("Mapped objects").wait_for(timeout=60_000)
                    wait_until(
                        lambda: node is not None and len(node.server.get_clients()) > 0,
                        30.0,
                        "the browser's connection",
                    )
                    time.sleep(2.0)  # the initial scene is sent; measure the steady state
                    rows.append(("browser connected", *measure(node, a.seconds, latencies, drawn)))
                    browser.close()
        finally:
            stop.set()
            if thread is not None:
                thread.join(10.0)
            if node is not None:
                node.close()
            if bus is not None:
                bus.close()
            feeder.send_signal(signal.SIGTERM)
            feeder.wait(30)

    print(
        f"\ndashboard at {RATE:g} Hz ({len(STREAMS)} streams; render loop "
        f"{settings.render_rate:g} Hz, heat map at most {settings.heatmap_rate:g} Hz), "
        f"{a.seconds:g} s each, {os.cpu_count()} cores"
    )

    def percent(v: object) -> str:
        return f"{v:.1f}%"

    def ms(v: object) -> str:
        return f"{v:.1f} ms"

    table = Table(
        [
            Column("", 18, align="<"),
            Column("CPU median", 10, percent),
            Column("CPU p90", 8, percent),
            Column("grids in", 9),
            Column("drawn", 6),
            Column("latency median", 15, ms, missing="-"),
            Column("p90", 8, ms),
            Column("max", 8, ms),
        ]
    )
    for name, cpu, lat, seen, n in rows:
        lat_ms = [x * 1e3 for x in lat]
        table.row(
            name,
            100 * median(cpu),
            100 * percentile(cpu, 90, "nearest"),
            seen,
            n,
            *(
                (median(lat_ms), percentile(lat_ms, 90, "nearest"), max(lat_ms))
                if lat_ms
                else (None, None, None)
            ),
        )
    print(
        "CPU: this process's user+system time per wall second (100% = one core); "
        "latency: grid wall_time -> its heat map handed to viser"
    )


if __name__ == "__main__":
    main()
