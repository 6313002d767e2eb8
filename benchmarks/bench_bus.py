"""Foundation benchmark: frame render + publish, bus round trips, supervisor start-up.

    python -m benchmarks.bench_bus [--repeats N]

Everything runs on loopback on free ports: an embedded router in this process, the echo
responder (``services.ping``) in a child process. Round trips go test -> router ->
ping -> router -> test, with a decode and re-encode in the responder, as any service's
would. Peers: the same trip with raw bytes through plain zenoh sessions (no codec), as
the ratio 'typed / raw', the trips interleaved one by one so that both see the same
load. Targets: 320x240 frame < 20 ms (issue 2); issue 16's figure 1, typed Frame/1
640x480 round trip / raw round trip of the same bytes <= 1.3; figure 6, stack start-up /
the slowest single service's own start <= 1.5.

    python -m benchmarks.bench_bus --only round_trips --repeats 300
"""

from __future__ import annotations

import argparse
import contextlib
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from pathlib import Path

import httpx
import numpy as np
import zenoh

from benchmarks.common import ROOT, Column, Table, free_port, median, record, summarize
from schemas import encode
from schemas.keys import SIM_FRAME, Topic
from schemas.messages import CameraInfo, Frame, Goal, Pose
from services.bus import BusConfig, open_bus
from services.bus.config import RouterConfig
from services.bus.zenoh_bus import Router, zenoh_config
from services.foundation.scenario import load_scenario
from services.simulator.config import CameraSettings, SimulatorSettings
from services.simulator.node import frame_message
from services.simulator.world import SimWorld


class Rows:
    """The table of one section: case, median, p90 and p99 in ms, and a ratio."""

    def __init__(self, title: str) -> None:
        self.table = Table(
            [
                Column("case", 44, align="<"),
                Column("median ms", 9, ".3f"),
                Column("p90 ms", 9, ".3f"),
                Column("p99 ms", 9, ".3f"),
                Column("ratio", 7, ".2f"),
            ],
            title=f"\n{title}",
        )

    def row(self, name: str, xs: list[float], ratio: float | None = None) -> None:
        """``xs`` in s."""
        st = summarize(xs, 1e3)
        self.table.row(name, st.median, st.p90, st.p99, ratio)


def bench_frames(endpoint: str, repeats: int) -> None:
    rows = Rows("frame render + publish (corridor scene, TinyRenderer)")
    bus = open_bus("bench", BusConfig(connect=[endpoint]))
    pub = bus.publisher(SIM_FRAME)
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
        rows.row(f"{w}x{h} render", render)
        rows.row(f"{w}x{h} build message (validate)", build)
        rows.row(f"{w}x{h} encode + publish", publish)
        rows.row(f"{w}x{h} total", total)
    bus.close()


def start_ping(endpoint: str) -> subprocess.Popen[bytes]:
    return subprocess.Popen(
        [
            sys.executable,
            "-m",
            "services.ping",
            "--connect",
            endpoint,
            "--log-level",
            "WARNING",
        ],
        cwd=ROOT,
        start_new_session=True,
    )


class RawPeer:
    """The peer: two plain zenoh sessions echoing raw bytes (no codec, no validation).

    The echo takes its payload into Python (``to_bytes``) and puts it back, as any
    client must; the receiving end either only notes the arrival ('arrival', the peer
    as measured before issue 16) or also takes the bytes ('bytes read'), which a typed
    round trip has to do and zenoh-python 1.10 cannot do without a copy (its ZBytes has
    no buffer protocol).
    """

    def __init__(self, endpoint: str, shared_memory: bool = True) -> None:
        cfg = BusConfig(connect=[endpoint], shared_memory=shared_memory)
        self.a = zenoh.open(zenoh_config(cfg))
        self.b = zenoh.open(zenoh_config(cfg))
        echo_pub = self.b.declare_publisher("raw/pong", express=True)
        self.b.declare_subscriber("raw/ping", lambda s: echo_pub.put(s.payload.to_bytes()))
        self.got = threading.Event()
        self.read = False

        def on_pong(sample: zenoh.Sample) -> None:
            if self.read:
                sample.payload.to_bytes()
            self.got.set()

        self.a.declare_subscriber("raw/pong", on_pong)
        self.pub = self.a.declare_publisher("raw/ping", express=True)

    def trip(self, payload: bytes, read: bool) -> float:
        self.read = read
        self.got.clear()
        t0 = time.perf_counter()
        self.pub.put(payload)
        if not self.got.wait(5.0):
            raise SystemExit("raw round trip timed out")
        return time.perf_counter() - t0

    def warm(self, payload: bytes) -> None:
        while True:
            self.got.clear()
            self.pub.put(payload)
            if self.got.wait(0.5):
                return

    def close(self) -> None:
        close_session(self.a)
        close_session(self.b)


def close_session(session: zenoh.Session) -> None:
    """Close a plain zenoh session: zenoh's stub leaves ``Session.close`` unannotated,
    and it takes nothing and returns None."""
    close: Callable[[], None] = session.close
    close()


BLOCK, WARM = 25, 5


def big_frame() -> Frame:
    depth = np.random.default_rng(0).uniform(0.3, 3.0, (480, 640)).astype(np.float32)
    cam = CameraInfo(
        width=640, height=480, fx=400.0, fy=400.0, cx=320.0, cy=239.0, T_base_camera=np.eye(4)
    )
    return Frame(
        rgb=np.zeros((480, 640, 3), np.uint8),
        depth=depth,
        instance=np.full((480, 640), -1, np.int32),
        instances=[],
        camera=cam,
        odometry=Pose(x=0.0, y=0.0, theta=0.0),
    )


def bench_round_trips(endpoint: str, repeats: int) -> None:
    rows = Rows(
        "bus round trip (test -> router -> ping -> router -> test), typed and raw interleaved"
    )
    bus = open_bus("bench", BusConfig(connect=[endpoint]))
    alive = bus.liveliness()
    ping = start_ping(endpoint)
    raw = RawPeer(endpoint)
    try:
        deadline = time.monotonic() + 30
        while not alive.is_alive("ping"):
            if time.monotonic() > deadline:
                raise SystemExit("ping responder did not come up")
            time.sleep(0.05)
        big = big_frame()
        size = len(encode(big))
        payloads = {
            "goal": b"x" * len(encode(Goal(x=1.0, y=2.0))),
            "frame": os.urandom(size),
            "depth": os.urandom(640 * 480 * 4),
        }
        typed: dict[str, list[float]] = {}
        arrival: dict[str, list[float]] = {}
        read: dict[str, list[float]] = {}
        for name, model, msg in (("goal", Goal, Goal(x=1.0, y=2.0)), ("frame", Frame, big)):
            pub = bus.publisher(Topic(f"diag/ping/{name}", model))
            box = bus.queue(Topic(f"diag/pong/{name}", model), maxlen=16)
            while True:  # warm up until the route exists
                pub.put(msg)
                if bus.wait(0.5) and box.drain():
                    break
            raw.warm(payloads[name])
            typed[name], arrival[name], read[name] = [], [], []

            def typed_trip() -> float:
                box.drain()  # noqa: B023
                t0 = time.perf_counter()
                sent = pub.put(msg)  # noqa: B023 (used within this iteration)
                while True:
                    bus.wait(1.0)
                    if any(g.frame_seq == sent.seq for g in box.drain()):  # noqa: B023
                        return time.perf_counter() - t0

            # blocks of BLOCK trips per kind, the kinds taking turns (both warm, both
            # under the same load over the run); the first WARM trips of a block are
            # not counted
            for _ in range(max(1, repeats // (BLOCK - WARM))):
                for out, trip in (
                    (typed[name], typed_trip),
                    (arrival[name], lambda: raw.trip(payloads[name], False)),  # noqa: B023
                    (read[name], lambda: raw.trip(payloads[name], True)),  # noqa: B023
                ):
                    times = [trip() for _ in range(BLOCK)]
                    out.extend(times[WARM:])
        med = median
        for name, label in (
            ("goal", "Goal/1 (small)"),
            ("frame", "Frame/1 640x480 (rgb+depth+mask)"),
        ):
            rows.row(f"{label}, typed bus", typed[name], med(typed[name]) / med(read[name]))
            rows.row("  raw bytes, peer reads them (peer)", read[name], 1.0)
            rows.row(
                "  raw bytes, peer notes arrival only",
                arrival[name],
                med(typed[name]) / med(arrival[name]),
            )
        depth = [raw.trip(payloads["depth"], read=False) for _ in range(repeats)]
        rows.row("raw bytes of one 640x480 float32 depth (1.2 MB)", depth)
        raw.close()
        tcp = RawPeer(endpoint, shared_memory=False)
        tcp.warm(payloads["depth"])
        off = [tcp.trip(payloads["depth"], read=False) for _ in range(repeats)]
        tcp.close()
        rows.row("the same, zenoh shared memory off (TCP copy)", off, med(off) / med(depth))
        ratio = med(typed["frame"]) / med(read["frame"])
        print(
            f"(Frame/1 640x480 payload: {size / 1e6:.2f} MB; ratio = typed / raw, medians "
            f"of {len(typed['frame'])} trips each, in alternating blocks of {BLOCK - WARM})"
        )
        record(
            "1",
            ratio,
            f"{med(typed['frame']) * 1e3:.2f} ms typed, "
            f"{med(read['frame']) * 1e3:.2f} ms raw read, "
            f"{med(typed['frame']) / med(arrival['frame']):.2f}x raw arrival-only",
        )
    finally:
        os.killpg(ping.pid, signal.SIGTERM)
        ping.wait()
        bus.close()


def single_starts(stack_path: Path, repeats: int) -> dict[str, list[float]]:
    """Each service of the stack alone, the exact command the supervisor runs, on a
    router of this process: seconds from spawn (import and all) to its liveliness
    token."""
    from services.foundation.stack import load_stack
    from services.supervisor.node import Supervisor

    stack = load_stack(str(stack_path))
    port = free_port()
    stack.router.listen = [f"tcp/127.0.0.1:{port}"]
    router = Router(RouterConfig(listen=stack.router.listen))
    bus = open_bus("bench", BusConfig(connect=stack.router.listen, namespace=stack.namespace))
    alive = bus.liveliness()
    sup = Supervisor(stack)
    out: dict[str, list[float]] = {s.name: [] for s in stack.services}
    try:
        for _ in range(repeats):
            for spec in stack.services:
                t0 = time.perf_counter()
                p = subprocess.Popen(
                    sup.command(spec),
                    cwd=stack_path.parent,
                    stdout=subprocess.DEVNULL,
                    stderr=subprocess.DEVNULL,
                    start_new_session=True,
                )
                while not alive.is_alive(spec.name):
                    if p.poll() is not None:
                        raise SystemExit(f"{spec.name} exited during start-up")
                    time.sleep(0.005)
                out[spec.name].append(time.perf_counter() - t0)
                os.killpg(p.pid, signal.SIGTERM)
                p.wait(timeout=30)
                while alive.is_alive(spec.name):
                    time.sleep(0.005)
    finally:
        bus.close()
        router.close()
    return out


def bench_startup(repeats: int) -> None:
    rows = Rows("supervisor start-up of the default stack (until /health says ready)")
    times, internal = [], []
    singles: dict[str, list[float]] = {}
    for _ in range(repeats):  # stack and single starts take turns: the same load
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
                cwd=tmp,
                stdout=subprocess.DEVNULL,
                stderr=subprocess.DEVNULL,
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
            for name, xs in single_starts(path, 1).items():
                singles.setdefault(name, []).extend(xs)
    n = (ROOT / "compose" / "default.toml").read_text().count("[[services]]")
    med = median
    slowest = max(singles, key=lambda k: med(singles[k]))
    rows.row(f"process start to ready ({n} services)", times, med(times) / med(singles[slowest]))
    rows.row(
        "supervisor's own start (router up to last token)",
        internal,
        med(internal) / med(singles[slowest]),
    )
    for name, xs in sorted(singles.items(), key=lambda kv: -med(kv[1])):
        rows.row(
            f"  {name} alone, spawn to token" + (" (slowest: peer)" if name == slowest else ""),
            xs,
            med(xs) / med(singles[slowest]),
        )
    record(
        "6",
        med(times) / med(singles[slowest]),
        f"{med(times):.2f} s to /health ready, slowest alone {slowest} "
        f"{med(singles[slowest]):.2f} s",
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=100)
    ap.add_argument(
        "--only",
        choices=["frames", "round_trips", "startup"],
        action="append",
        help="run only these sections (repeatable)",
    )
    args = ap.parse_args()
    only = set(args.only or ["frames", "round_trips", "startup"])
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = Router(RouterConfig(listen=[endpoint]))
    try:
        if "frames" in only:
            bench_frames(endpoint, args.repeats)
        if "round_trips" in only:
            bench_round_trips(endpoint, args.repeats)
    finally:
        router.close()
    if "startup" in only:
        bench_startup(max(5, args.repeats // 20))


if __name__ == "__main__":
    main()
