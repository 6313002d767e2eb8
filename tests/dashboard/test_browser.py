"""The dashboard of a running stack in a real headless Chromium (Debian's ``chromium``,
driven by Playwright with ``executable_path``).

The supervisor starts the closed loop on ``narrow_gap`` in real time with the dashboard
(the run's own stack file, :func:`services.runner.stack.stack_toml`, with the dashboard
on a free port and a fixed initial camera); the test sends the scenario's goal, starts
the clock, pauses it once the robot is at the gap until the browser shows the robot and
the CBF layer (unsafe red and cautious orange pixels), runs on until the controller's
panel says ok again, takes the screenshot and pauses; then it checks that the panel lists
both drawers, and that a click on the floor publishes a Goal/1 from the dashboard at the
clicked floor point.

Skipped when /usr/bin/chromium is absent (``apt-get install -y chromium``) or the
``playwright`` package cannot be imported. The screenshot is saved to
``$SEMNAV_ARTIFACT_DIR`` (default: the test's tmp dir); ``docs/figures/dashboard.png``
is this screenshot.
"""

from __future__ import annotations

import io
import math
import os
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from matplotlib.image import imread

from schemas.keys import GOAL, SIM_TRUTH
from schemas.messages import Goal, SimControl
from services.bus import Queue
from services.runner.config import RunSettings
from services.runtime import toml_value
from tests.conftest import Procs
from tests.dashboard.chromium import HAVE_PLAYWRIGHT, NEEDS_BROWSER, launch
from tests.stack_harness import StackUnderTest
from tests.util import free_port, wait_for

W, H = 1440, 900  # viewport, CSS px
FOV = math.radians(75.0)  # viser's default vertical fov of the initial camera
CAMERA_POSITION = (1.0, -3.4, 3.2)  # m: behind and right of the gap, looking at it
CAMERA_LOOK_AT = (3.5, 0.3, 0.0)
PAUSE_AT_X = 2.6  # m: the robot is at the gap's entry (drawer faces at x = 2.75)

if HAVE_PLAYWRIGHT:
    from playwright.sync_api import Page, sync_playwright

pytestmark = NEEDS_BROWSER


class DashboardStack(StackUnderTest):
    """The closed loop plus the dashboard under a supervisor, observed by a test bus."""

    def __init__(self, out: Path, procs: Procs) -> None:
        self.dashboard_port = free_port()
        settings = RunSettings(
            scenario="narrow_gap",
            out=out,
            max_time=60.0,
            dashboard=True,
            clock="realtime",
            set={"dashboard": {"port": self.dashboard_port}},
        )

        def camera(text: str) -> str:
            # the camera is a list, which RunSettings.set does not take: patch the line in
            old = f"set = {toml_value({'port': self.dashboard_port})}"
            assert old in text
            return text.replace(
                old,
                "set = "
                + toml_value(
                    {
                        "port": self.dashboard_port,
                        "camera_position": list(CAMERA_POSITION),
                        "camera_look_at": list(CAMERA_LOOK_AT),
                    }
                ),
            )

        super().__init__(
            out,
            procs,
            settings,
            {"simulator", "perception", "mapper", "cbf", "planner", "controller", "dashboard"},
            patch=camera,
            observer="test",
        )
        self.truth = self.bus.latest(SIM_TRUTH)
        self.goals: Queue[Goal] = self.bus.queue(GOAL, maxlen=1000)
        self.bus.start()

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.dashboard_port}"

    def start_driving(self) -> None:
        """Send the scenario's goal until the controller has it, then start the clock."""
        self.send_goal()
        self.control.put(SimControl(action="resume"))


@pytest.fixture
def stack(tmp_path: Path, procs: Procs) -> Iterator[DashboardStack]:
    s = DashboardStack(tmp_path / "run", procs)
    yield s
    s.close()


@pytest.fixture
def page() -> Iterator[Page]:
    with sync_playwright() as pw:
        browser = launch(pw)
        try:
            yield browser.new_page(viewport={"width": W, "height": H})
        finally:
            browser.close()


def floor_point(px: float, py: float) -> tuple[float, float]:
    """Where the pixel (px, py) of the viewport meets the floor, from the configured
    initial camera (pinhole, vertical fov, looking at ``CAMERA_LOOK_AT`` with +z up)."""
    pos, look = np.asarray(CAMERA_POSITION, float), np.asarray(CAMERA_LOOK_AT, float)
    f = (look - pos) / np.linalg.norm(look - pos)
    right = np.cross(f, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, f)
    t = math.tan(FOV / 2.0)
    d = f + (2 * px / W - 1) * t * (W / H) * right - (2 * py / H - 1) * t * up
    s = -pos[2] / d[2]
    return float(pos[0] + s * d[0]), float(pos[1] + s * d[1])


def pixel_counts(png: bytes) -> tuple[int, int, int, float]:
    """(unsafe red, cautious orange, robot grey) pixels and the image's std."""
    img = (imread(io.BytesIO(png))[..., :3] * 255).astype(np.int32)
    assert img.shape == (H, W, 3)
    r, g, b = img[..., 0], img[..., 1], img[..., 2]
    unsafe = (r > 180) & (g < 90) & (b < 90)  # zero contour and unsafe heat map
    cautious = (r > 200) & (g > 120) & (g < 200) & (b < 90)  # the cutoff contour
    robot = (np.abs(r - 60) < 25) & (np.abs(g - 60) < 25) & (np.abs(b - 70) < 25)
    return int(unsafe.sum()), int(cautious.sum()), int(robot.sum()), float(img.std())


def close_webgl_toast(page: Page) -> None:
    """Dismiss viser's 'Software WebGL rendering detected' notification if shown."""
    toast = page.locator(".mantine-Notification-root", has_text="Software WebGL")
    if toast.count() > 0:
        toast.first.locator("button").first.click()
        toast.first.wait_for(state="detached", timeout=10_000)


def test_dashboard_of_a_running_stack(stack: DashboardStack, page: Page, tmp_path: Path) -> None:
    page.goto(stack.url)
    page.wait_for_selector("canvas", timeout=60_000)
    page.get_by_text("Mapped objects").wait_for(timeout=60_000)
    close_webgl_toast(page)
    stack.start_driving()  # in real time: the screenshot shows the loop running

    counts: list[tuple[int, int, int, float]] = []
    shot: dict[str, Any] = {}

    def at_gap_and_drawn() -> bool:
        """Pause the clock once the robot is at the gap, then screenshot; True when the
        robot, unsafe and cautious colours are all on screen (viser fades the scene in,
        so the first frames are pale)."""
        if "paused" not in shot:
            t = stack.truth.peek()
            if t is None or t.robot.x < PAUSE_AT_X:
                return False
            stack.control.put(SimControl(action="pause"))  # the shot shows the gap
            shot["paused"] = t.robot.x
        shot["png"] = page.screenshot()
        return drawn(shot["png"])

    def drawn(png: bytes) -> bool:
        c = pixel_counts(png)
        counts.append(c)
        return c[3] > 20.0 and c[0] > 2000 and c[1] > 300 and c[2] > 200

    try:
        wait_for(
            at_gap_and_drawn,
            60.0,
            "the robot at the gap, robot and CBF layer in the screenshot",
            interval=0.1,
        )
        # the figure shows the loop running: on again until the panel says ok, then the shot
        stack.control.put(SimControl(action="resume"))
        wait_for(
            lambda: "status ok" in page.inner_text("body"),
            30.0,
            "the controller panel's status ok after the resume",
            interval=0.05,
        )
        shot["png"] = page.screenshot()
        stack.control.put(SimControl(action="pause"))  # the click's goal must not move it on
        assert drawn(shot["png"]), counts[-1]
    finally:
        out_dir = Path(os.environ.get("SEMNAV_ARTIFACT_DIR", tmp_path))
        out_dir.mkdir(parents=True, exist_ok=True)
        if "png" in shot:
            (out_dir / "dashboard.png").write_bytes(shot["png"])
    print("pixel counts (unsafe, cautious, robot, std) per screenshot:", counts)
    t = stack.truth.peek()
    assert t is not None and t.collisions == 0
    text = page.inner_text("body")
    assert "semnav dashboard" in text and "Mapped objects" in text
    assert "drawer_wheeled" in text and "drawer_static" in text  # the object table

    stack.goals.drain()  # the test's own goals
    px, py = 300.0, 700.0  # on the floor, left of the panel, in front of the camera
    page.mouse.click(px, py)

    def dashboard_goal() -> Goal | None:
        return next((g for g in stack.goals.drain() if g.source == "dashboard"), None)

    goal = wait_for(dashboard_goal, 30.0, "a Goal from the dashboard's click", 0.05)
    ex, ey = floor_point(px, py)
    assert (goal.x, goal.y) == pytest.approx((ex, ey), abs=0.3)
