"""Debian's Chromium, headless, as the browser tests and bench_dashboard drive it.

viser draws its scene with WebGL; a headless Chromium without a GPU gets it from ANGLE on
SwiftShader (software GL), which these flags select.
"""

from __future__ import annotations

import importlib.util
import os
from typing import TYPE_CHECKING

import pytest

if TYPE_CHECKING:
    from playwright.sync_api import Browser, Playwright

CHROMIUM = "/usr/bin/chromium"
HAVE_PLAYWRIGHT = importlib.util.find_spec("playwright") is not None
NEEDS_BROWSER = [
    pytest.mark.skipif(
        not os.path.exists(CHROMIUM),
        reason="needs Debian's chromium at /usr/bin/chromium (apt-get install -y chromium)",
    ),
    pytest.mark.skipif(
        not HAVE_PLAYWRIGHT,
        reason="needs the playwright package (pip install playwright; its browsers are not needed)",
    ),
]
"""The marks of a test that drives :data:`CHROMIUM` through Playwright."""
FLAGS = [
    "--no-sandbox",
    "--enable-unsafe-swiftshader",
    "--disable-background-networking",
    "--use-gl=angle",
    "--use-angle=swiftshader",
]


def launch(pw: Playwright) -> Browser:
    """A headless :data:`CHROMIUM` with :data:`FLAGS`, through Playwright's ``pw``."""
    return pw.chromium.launch(executable_path=CHROMIUM, headless=True, args=FLAGS)
