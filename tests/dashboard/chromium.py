"""Debian's Chromium, headless, as the dashboard's browser test and bench_dashboard drive it.

viser draws its scene with WebGL; a headless Chromium without a GPU gets it from ANGLE on
SwiftShader (software GL), which these flags select.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from playwright.sync_api import Browser, Playwright

CHROMIUM = "/usr/bin/chromium"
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
