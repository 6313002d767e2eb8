"""The dashboard in a real headless Chromium (Debian's ``chromium``): the page is served,
the scene renders the robot and the CBF layer, and the panel shows the object table.

Skipped when /usr/bin/chromium is absent (``apt-get install -y chromium``). The
screenshot is saved to ``$SEMNAV_ARTIFACT_DIR`` (default: the test's tmp dir).
"""

from __future__ import annotations

import os
import shutil
import subprocess
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from matplotlib.image import imread

from tests.dashboard.fixtures import messages
from tests.dashboard.harness import Harness

CHROMIUM = "/usr/bin/chromium"
pytestmark = pytest.mark.skipif(
    not os.path.exists(CHROMIUM),
    reason="needs Debian's chromium at /usr/bin/chromium (apt-get install -y chromium)",
)
FLAGS = [
    "--headless", "--no-sandbox", "--disable-gpu", "--enable-unsafe-swiftshader",
    "--use-gl=angle", "--use-angle=swiftshader", "--disable-quic", "--no-first-run",
    "--disable-background-networking", "--disable-component-update", "--disable-sync",
    "--window-size=1280,800", "--virtual-time-budget=5000",
]


@pytest.fixture
def running() -> Iterator[Harness]:
    """A dashboard that has drawn one message of every stream. The render loop is not
    left running, so the page gets no further updates and Chromium's virtual time
    (which only advances while the page is idle) runs out quickly."""
    h = Harness()
    for k, m in messages().items():
        h.publish(k, m)
    h.node.step()
    assert h.node.view.renders.get("heat") == 1 and h.node.view.renders.get("library") == 1
    yield h
    h.close()


def chromium(tmp: Path, *args: str) -> subprocess.CompletedProcess[str]:
    profile = tmp / f"profile{len(list(tmp.iterdir()))}"
    profile.mkdir()
    return subprocess.run(
        [CHROMIUM, *FLAGS, f"--user-data-dir={profile}", *args],
        capture_output=True, text=True, timeout=90, check=False,
    )


def test_dashboard_page_renders_scene_and_panels(running: Harness, tmp_path: Path) -> None:
    shot = tmp_path / "dashboard.png"
    r = chromium(tmp_path, f"--screenshot={shot}", "--dump-dom", running.url)
    assert shot.exists(), r.stderr[-2000:]
    dom = r.stdout
    out_dir = Path(os.environ.get("SEMNAV_ARTIFACT_DIR", tmp_path))
    out_dir.mkdir(parents=True, exist_ok=True)
    if out_dir != tmp_path:
        shutil.copy(shot, out_dir / "dashboard.png")
    img = (imread(shot)[..., :3] * 255).astype(np.int32)
    assert img.shape == (800, 1280, 3)
    assert img.std() > 20.0  # not a blank page
    r_, g_, b_ = img[..., 0], img[..., 1], img[..., 2]
    unsafe = (r_ > 180) & (g_ < 90) & (b_ < 90)  # the zero contour and the unsafe heat map
    cautious = (r_ > 200) & (g_ > 120) & (g_ < 200) & (b_ < 90)  # the cutoff contour
    robot = (np.abs(r_ - 60) < 25) & (np.abs(g_ - 60) < 25) & (np.abs(b_ - 70) < 25)
    assert unsafe.sum() > 2000 and cautious.sum() > 300 and robot.sum() > 300, (
        unsafe.sum(), cautious.sum(), robot.sum())

    assert "semnav dashboard" in dom
    assert "Mapped objects" in dom and "drawer_wheeled" in dom and "drawer_static" in dom
    assert "status <strong>ok</strong>" in dom or "status ok" in dom.replace("<strong>", "")
