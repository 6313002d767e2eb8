"""The dashboard in a real headless Chromium (Debian's ``chromium``, driven over the
DevTools protocol): the page loads, the scene shows the robot and the CBF layer, the
panel shows the object table, and a click on the floor publishes a Goal on the bus.

Skipped when /usr/bin/chromium is absent (``apt-get install -y chromium``). The
screenshot is saved to ``$SEMNAV_ARTIFACT_DIR`` (default: the test's tmp dir).
"""

from __future__ import annotations

import math
import os
import shutil
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from matplotlib.image import imread

from schemas.messages import Goal
from tests.dashboard.cdp import Browser
from tests.dashboard.fixtures import messages
from tests.dashboard.harness import Harness
from tests.util import wait_for

CHROMIUM = "/usr/bin/chromium"
W, H = 1280, 800
pytestmark = pytest.mark.skipif(
    not os.path.exists(CHROMIUM),
    reason="needs Debian's chromium at /usr/bin/chromium (apt-get install -y chromium)",
)


@pytest.fixture
def dashboard() -> Iterator[Harness]:
    """A dashboard that has drawn one message of every stream."""
    h = Harness()
    for k, m in messages().items():
        h.publish(k, m)
    h.node.step()
    h.goals.drain()  # the fixture's own goal
    yield h
    h.close()


@pytest.fixture
def browser(tmp_path: Path) -> Iterator[Browser]:
    b = Browser(CHROMIUM, tmp_path / "profile", W, H)
    yield b
    b.close()


def expected_click(h: Harness, px: float, py: float) -> tuple[float, float]:
    """Where a click at pixel (px, py) meets the floor, from viser's initial camera
    (pinhole, vertical fov, looking at ``look_at`` with +z up)."""
    cam = h.node.server.initial_camera
    pos, look = np.asarray(cam.position, float), np.asarray(cam.look_at, float)
    f = (look - pos) / np.linalg.norm(look - pos)
    right = np.cross(f, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, f)
    t = math.tan(cam.fov / 2.0)
    d = f + (2 * px / W - 1) * t * (W / H) * right - (2 * py / H - 1) * t * up
    s = -pos[2] / d[2]
    return float(pos[0] + s * d[0]), float(pos[1] + s * d[1])


def test_dashboard_in_chromium(dashboard: Harness, browser: Browser, tmp_path: Path) -> None:
    browser.call("Page.navigate", url=dashboard.url)
    wait_for(lambda: browser.evaluate(
        "!!document.body && document.body.innerText.includes('Mapped objects')"),
        60.0, "the dashboard's object table in the page")
    text = browser.evaluate("document.body.innerText")
    assert "semnav dashboard" in text
    assert "drawer_wheeled" in text and "drawer_static" in text and "status ok" in text
    wait_for(lambda: browser.evaluate("document.querySelectorAll('canvas').length > 0"),
             30.0, "the scene canvas")
    wait_for(lambda: len(dashboard.node.server.get_clients()) > 0, 30.0, "client connected")

    shot = tmp_path / "dashboard.png"
    counts: list[tuple[int, int, int]] = []

    def scene_drawn() -> bool:
        """Screenshot; True once the robot, unsafe and cautious colours are all there
        (viser fades the scene in, so the first frames are pale)."""
        browser.screenshot(shot)
        img = (imread(shot)[..., :3] * 255).astype(np.int32)
        assert img.shape == (H, W, 3)
        r, g, b = img[..., 0], img[..., 1], img[..., 2]
        unsafe = (r > 180) & (g < 90) & (b < 90)  # zero contour and unsafe heat map
        cautious = (r > 200) & (g > 120) & (g < 200) & (b < 90)  # the cutoff contour
        robot = (np.abs(r - 60) < 25) & (np.abs(g - 60) < 25) & (np.abs(b - 70) < 25)
        counts.append((int(unsafe.sum()), int(cautious.sum()), int(robot.sum())))
        return img.std() > 20.0 and counts[-1][0] > 2000 and counts[-1][1] > 300 \
            and counts[-1][2] > 200

    try:
        wait_for(scene_drawn, 60.0, "robot and CBF layer in the screenshot", interval=0.5)
    finally:
        out_dir = Path(os.environ.get("SEMNAV_ARTIFACT_DIR", tmp_path))
        out_dir.mkdir(parents=True, exist_ok=True)
        if out_dir != tmp_path and shot.exists():
            shutil.copy(shot, out_dir / "dashboard.png")
    print("pixel counts (unsafe, cautious, robot) per screenshot:", counts)

    px, py = 420.0, 620.0  # on the floor, left of the panel
    browser.click(px, py)
    goal: Goal = wait_for(dashboard.goals.take, 30.0, "a Goal from the click")
    ex, ey = expected_click(dashboard, px, py)
    assert (goal.x, goal.y) == pytest.approx((ex, ey), abs=0.3)
    assert goal.source == "dashboard"
