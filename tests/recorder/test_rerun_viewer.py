"""A semnav recording opened in a real viewer: Rerun's web viewer (from the rerun-sdk
wheel) serving the file on loopback, rendered by headless Chromium (Debian's
``chromium``, driven by Playwright), shows the recording's camera image.

The file is written by the recorder from frames whose RGB image has a green block on
grey; the test waits (polling screenshots, not sleeping) until Rerun's camera view shows
that green block. Skipped with the reason when Chromium, Playwright or rerun-sdk is
missing. Slow: compiling Rerun's 48 MB wasm viewer with a software rasteriser takes
from one to several minutes on a shared 2-core machine. The screenshot is saved to
``$SEMNAV_ARTIFACT_DIR`` (default: the test's tmp dir); docs/figures/recording_rerun.png
is the same view of a ``semnav run scene_change --record`` file.
"""

from __future__ import annotations

import base64
import importlib.util
import io
import os
import socket
import time
from pathlib import Path

import numpy as np
import pytest
from matplotlib.image import imread

from schemas.keys import POSE, SIM_FRAME, SIM_TRUTH
from schemas.messages import CameraInfo, Frame, GroundTruth, Pose, PoseEstimate
from services.bus import FakeBus, FakeHub
from services.recorder.node import Recorder
from tests.conftest import Procs
from tests.dashboard.chromium import CHROMIUM, HAVE_PLAYWRIGHT, NEEDS_BROWSER
from tests.schemas.samples import centred_camera
from tests.util import free_port, wait_for

FLAGS = [
    "--no-sandbox",
    "--disable-gpu",
    "--enable-unsafe-swiftshader",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
]
GREEN = (40, 170, 80)

if HAVE_PLAYWRIGHT:
    from playwright.sync_api import Error as PlaywrightError
    from playwright.sync_api import sync_playwright

pytestmark = [
    pytest.mark.slow,
    *NEEDS_BROWSER,
    pytest.mark.skipif(
        importlib.util.find_spec("rerun_cli") is None,
        reason="needs rerun-sdk (pip install rerun-sdk)",
    ),
]


def write_recording(path: Path) -> None:
    hub = FakeHub()
    rec = Recorder(FakeBus("recorder", hub), path, clock="lockstep")
    sim, per = FakeBus("simulator", hub), FakeBus("perception", hub)
    frames = sim.publisher(SIM_FRAME)
    truth = sim.publisher(SIM_TRUTH)
    poses = per.publisher(POSE)
    rgb = np.full((240, 320, 3), 110, np.uint8)
    rgb[60:180, 100:220] = GREEN
    cam = np.eye(4)
    cam[:3, :3] = [[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]]
    cam[:3, 3] = [0.1, 0.0, 0.5]
    rec.start()
    for i in range(5):
        t = 0.2 * i
        frames.put(
            Frame(
                stamp=t,
                rgb=rgb,
                depth=np.full((240, 320), 2.0, np.float32),
                instance=np.full((240, 320), -1, np.int32),
                instances=[],
                camera=CameraInfo.model_validate(centred_camera(320, 240, 250.0, cam)),
                odometry=Pose(x=0.1 * i, y=0.0, theta=0.0),
            )
        )
        truth.put(
            GroundTruth(
                stamp=t,
                robot=Pose(x=0.1 * i, y=0.0, theta=0.0),
                objects=[],
                collisions=0,
                in_collision=False,
                clearance=1.0,
            )
        )
        poses.put(PoseEstimate(stamp=t, x=0.1 * i, y=0.01, theta=0.0))
    rec.stop()


def green_pixels(png: bytes) -> int:
    img = (imread(io.BytesIO(png), format="png")[..., :3] * 255).astype(int)
    r, g, b = img[..., 0], img[..., 1], img[..., 2]
    return int(np.count_nonzero((g > r + 60) & (g > b + 40) & (g > 120)))


def listening(port: int) -> bool:
    with socket.socket() as s:
        return s.connect_ex(("127.0.0.1", port)) == 0


@pytest.mark.timeout(1200)
def test_rerun_web_viewer_shows_a_semnav_recording(tmp_path: Path, procs: Procs) -> None:
    path = tmp_path / "viewer.mcap"
    write_recording(path)
    web, grpc = free_port(), free_port()
    env = {**os.environ, "RERUN_TELEMETRY": "0"}
    with (tmp_path / "rerun.log").open("wb") as log:  # the child keeps its own copy
        procs.start(
            "-m",
            "rerun_cli",
            str(path),
            "--serve-web",
            "--bind",
            "127.0.0.1",
            "--web-viewer-port",
            str(web),
            "--port",
            str(grpc),
            env=env,
            stdout=log,
            stderr=log,
        )
    wait_for(lambda: listening(web) and listening(grpc), 60.0, "rerun's web viewer")
    url = (
        f"http://127.0.0.1:{web}/?url=rerun%2Bhttp%3A%2F%2F127.0.0.1%3A{grpc}%2Fproxy"
        "&renderer=webgl"
    )
    artifacts = Path(os.environ.get("SEMNAV_ARTIFACT_DIR", tmp_path))
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, headless=True, args=FLAGS)
        try:
            page = browser.new_page(viewport={"width": 1600, "height": 1000})
            page.goto(url, wait_until="commit")
            cdp = page.context.new_cdp_session(page)
            shot = b""
            deadline = time.monotonic() + 900.0
            while time.monotonic() < deadline:
                # Playwright's own screenshot waits for web fonts the page asks the
                # internet for; the DevTools capture does not
                try:
                    shot = base64.b64decode(cdp.send("Page.captureScreenshot")["data"])
                except PlaywrightError:  # no frame to capture yet (the page is loading)
                    shot = b""
                if shot and green_pixels(shot) > 2000:
                    break
                page.wait_for_timeout(5000)
        finally:
            browser.close()
    assert shot, "Chromium never rendered the page"
    (artifacts / "recording_rerun.png").write_bytes(shot)
    # the camera view shows the recorded image's green block (120x120 px, scaled)
    assert green_pixels(shot) > 2000, f"no camera image in {artifacts / 'recording_rerun.png'}"
