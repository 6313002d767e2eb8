"""Foundation benchmark: frame render + publish, bus round trips, supervisor start-up.

    python benchmarks/bench_bus.py [--repeats N]

Everything runs on loopback on free ports: an embedded router in this process, the echo
responder (``services.bus.ping``) in a child process. Round trips go test -> router ->
ping -> router -> test, with a decode and re-encode in the responder, as any service's
would. Peers: the same trip with raw bytes through plain zenoh sessions (no codec), as
the ratio 'bus / raw'. Targets (issue 2): 320x240 frame < 20 ms; depth-frame round trip
< 1 ms median.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import httpx
import numpy as np
import zenoh

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from schemas import encode  # noqa: E402
from schemas.messages import Frame, Goal, Pose  # noqa: E402
from services.bus import BusConfig, open_bus  # noqa: E402
from services.bus.config import RouterConfig  # noqa: E402
from services.bus.zenoh_bus import Router, zenoh_config  # noqa: E402
from services.simulator.config import CameraSettings, SimulatorSettings  # noqa: E402
from services.simulator.node import frame_message  # noqa: E402
from services.simulator.scenario import load_scenario  # noqa: E402
from services.simulator.world import SimWorld  # noqa: E402


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def stats(xs: list[float]) -> tuple[float, float, float]:
    a = np.asarray(xs) * 1e3
    return float(np.median(a)), float(np.percentile(a, 90)), float(np.percentile(a, 99))


def row(name: str, xs: list[float], ratio: float | None = None) -> None:
    med, p90, p99 = stats(xs)
    r = f"{ratio:7.2f}" if ratio is not None else "       "
    print(f"{name:44s} {med:9.3f} {p90:9.3f} {p99:9.3f} {r}")


def header(title: str) -> None:
    print(f"\n{title}\n{'case':44s} {'median ms':>9s} {'p90 ms':>9s} {'p99 ms':>9s} {'ratio':>7s}")


def bench_frames(endpoint: str, repeats: int) -> None:
    header("frame render + publish (corridor scene, TinyRenderer)")
    bus = open_bus("bench", BusConfig(connect=[endpoint]))
    pub = bus.publisher("sim/frame", Frame)
    for w, h in ((320, 240), (640, 480)):
        cam = CameraSettings(width=w, height=h)
        world = SimWorld(load_scenario("corridor"), SimulatorSettings(camera=cam))
        render, build, publish, total = [], [], [], []
        for k in range(repeats):
            world.step((0.2, 0.0, 0.05))
            t0 = time.perf_counter()
            f = world.render()
            t1 = time.perf_counter()
            msg = frame_message(f, Pose(x=0.0, y=0.0, theta=0.0), k)
            t2 = time.perf_counter()
            pub.put(msg)
            t3 = time.perf_counter()
            render.append(t1 - t0)
            build.append(t2 - t1)
            publish.append(t3 - t2)
            total.append(t3 - t0)
        world.close()
        row(f"{w}x{h} render", render)
        row(f"{w}x{h} build message (validate)", build)
        row(f"{w}x{h} encode + publish", publish)
        row(f"{w}x{h} total", total)
    bus.close()


def start_ping(endpoint: str) -> subprocess.Popen[bytes]:
    return subprocess.Popen(
        [
            sys.executable,
            "-m",
            "services.bus.ping",
            "--connect",
            endpoint,
            "--log-level",
            "WARNING",
        ],
        cwd=ROOT,
        start_new_session=True,
    )


def bench_round_trips(endpoint: str, repeats: int) -> None:
    header("bus round trip (test -> router -> ping -> router -> test)")
    bus = open_bus("bench", BusConfig(connect=[endpoint]))
    alive = bus.liveliness()
    ping = start_ping(endpoint)
    try:
        deadline = time.monotonic() + 30
        while not alive.is_alive("ping"):
            if time.monotonic() > deadline:
                raise SystemExit("ping responder did not come up")
            time.sleep(0.05)
        depth = np.random.default_rng(0).uniform(0.3, 3.0, (480, 640)).astype(np.float32)
        cam = {
            "width": 640,
            "height": 480,
            "fx": 400.0,
            "fy": 400.0,
            "cx": 320.0,
            "cy": 239.0,
            "T_base_camera": np.eye(4),
        }
        big = Frame(
            rgb=np.zeros((480, 640, 3), np.uint8),
            depth=depth,
            instance=np.full((480, 640), -1, np.int32),
            instances=[],
            camera=cam,
            odometry=Pose(x=0.0, y=0.0, theta=0.0),
        )
        results: dict[str, list[float]] = {}
        for name, model, msg in (("goal", Goal, Goal(x=1.0, y=2.0)), ("frame", Frame, big)):
            pub = bus.publisher(f"diag/ping/{name}", model)
            box = bus.queue(f"diag/pong/{name}", model, maxlen=16)
            while True:  # warm up until the route exists
                pub.put(msg)
                if bus.wait(0.5) and box.drain():
                    break
            times = []
            for _ in range(repeats):
                box.drain()
                t0 = time.perf_counter()
                sent = pub.put(msg)
                while True:
                    bus.wait(1.0)
                    got = box.drain()
                    if any(g.frame_seq == sent.seq for g in got):
                        break
                times.append(time.perf_counter() - t0)
            results[name] = times
        raw = raw_round_trips(endpoint, repeats, len(encode(big)))
        row(
            "Goal/1 (small), typed bus",
            results["goal"],
            statistics.median(results["goal"]) / statistics.median(raw["small"]),
        )
        row("raw bytes, plain zenoh (peer)", raw["small"], 1.0)
        row(
            "Frame/1 640x480 (rgb+depth+mask), typed bus",
            results["frame"],
            statistics.median(results["frame"]) / statistics.median(raw["big"]),
        )
        row("raw bytes of the same size (peer)", raw["big"], 1.0)
        row("raw bytes of one 640x480 float32 depth (1.2 MB)", raw["depth"])
        tcp = raw_round_trips(endpoint, repeats, len(encode(big)), shared_memory=False)
        row("the same, zenoh shared memory off (TCP copy)", tcp["depth"],
            statistics.median(tcp["depth"]) / statistics.median(raw["depth"]))
        print(f"(Frame/1 640x480 payload: {len(encode(big)) / 1e6:.2f} MB; ratio = bus / raw)")
    finally:
        os.killpg(ping.pid, signal.SIGTERM)
        ping.wait()
        bus.close()


def raw_round_trips(endpoint: str, repeats: int, big_size: int,
                    shared_memory: bool = True) -> dict[str, list[float]]:
    """The peer: plain zenoh sessions echoing raw bytes (no codec, no validation)."""
    cfg = BusConfig(connect=[endpoint], shared_memory=shared_memory)
    a = zenoh.open(zenoh_config(cfg))
    b = zenoh.open(zenoh_config(cfg))
    echo_pub = b.declare_publisher("raw/pong", express=True)
    b.declare_subscriber("raw/ping", lambda s: echo_pub.put(s.payload.to_bytes()))
    got = threading.Event()
    a.declare_subscriber("raw/pong", lambda s: got.set())
    pub = a.declare_publisher("raw/ping", express=True)
    out: dict[str, list[float]] = {}
    for name, payload in (("small", b"x" * 200), ("big", os.urandom(big_size)),
                          ("depth", os.urandom(640 * 480 * 4))):
        while True:
            got.clear()
            pub.put(payload)
            if got.wait(0.5):
                break
        times = []
        for _ in range(repeats):
            got.clear()
            t0 = time.perf_counter()
            pub.put(payload)
            got.wait(5.0)
            times.append(time.perf_counter() - t0)
        out[name] = times
    a.close()
    b.close()
    return out


def bench_startup(repeats: int) -> None:
    header("supervisor start-up of the default stack (until /health says ready)")
    times, internal = [], []
    for _ in range(repeats):
        api = free_port()
        with tempfile.TemporaryDirectory() as tmp:
            stack = (ROOT / "compose" / "default.toml").read_text()
            path = Path(tmp) / "stack.toml"
            path.write_text(stack)
            t0 = time.perf_counter()
            p = subprocess.Popen(
                [
                    sys.executable,
                    "-m",
                    "services.supervisor",
                    "--stack",
                    str(path),
                    "--router",
                    f"tcp/127.0.0.1:{free_port()}",
                    "--api-port",
                    str(api),
                    "--log-level",
                    "WARNING",
                ],
                cwd=ROOT,
                stdout=subprocess.DEVNULL,
            )
            while True:
                with contextlib.suppress(httpx.HTTPError):  # not listening yet
                    health = httpx.get(f"http://127.0.0.1:{api}/health", timeout=1.0).json()
                    if health["ready"]:
                        break
                time.sleep(0.01)
            times.append(time.perf_counter() - t0)
            internal.append(float(health["startup_seconds"]))
            p.send_signal(signal.SIGTERM)
            p.wait(timeout=30)
    n = (ROOT / "compose" / "default.toml").read_text().count("[[services]]")
    row(f"process start to ready ({n} services)", times)
    row("supervisor's own start_order (router up to last token)", internal)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=100)
    args = ap.parse_args()
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = Router(RouterConfig(listen=[endpoint]))
    try:
        bench_frames(endpoint, args.repeats)
        bench_round_trips(endpoint, args.repeats)
    finally:
        router.close()
    bench_startup(max(3, args.repeats // 20))


if __name__ == "__main__":
    main()
