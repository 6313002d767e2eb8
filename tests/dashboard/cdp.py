"""A minimal Chrome DevTools Protocol driver for headless Chromium (test helper).

Starts ``chromium --headless --remote-debugging-port=0``, reads the websocket address
it prints, and speaks CDP over ``websockets``' synchronous client (a dependency of
viser): navigate, evaluate JavaScript, click at a pixel, capture a PNG.
"""

from __future__ import annotations

import base64
import itertools
import json
import re
import subprocess
import time
from pathlib import Path
from typing import Any

from websockets.sync.client import ClientConnection, connect

FLAGS = [
    "--headless", "--no-sandbox", "--enable-unsafe-swiftshader", "--use-gl=angle",
    "--use-angle=swiftshader", "--disable-quic", "--no-first-run",
    "--disable-background-networking", "--disable-component-update", "--disable-sync",
    "--remote-debugging-port=0", "--remote-allow-origins=*",
]


class Browser:
    """One headless Chromium with one page, driven over CDP."""

    def __init__(self, executable: str, profile: Path, width: int, height: int,
                 timeout: float = 60.0) -> None:
        profile.mkdir(parents=True, exist_ok=True)
        self.log = profile / "chromium.log"  # a file, not a pipe: chromium logs a lot
        with self.log.open("w") as err:
            self.proc = subprocess.Popen(
                [executable, *FLAGS, f"--user-data-dir={profile}",
                 f"--window-size={width},{height}", "about:blank"],
                stdout=subprocess.DEVNULL, stderr=err,
            )
        self._ids = itertools.count(1)
        url = self._devtools_url(timeout)
        page = self._page_ws(url, timeout)
        self.ws: ClientConnection = connect(page, max_size=None, open_timeout=timeout)
        self.call("Page.enable")
        self.call("Runtime.enable")
        self.call("Emulation.setDeviceMetricsOverride", width=width, height=height,
                  deviceScaleFactor=1, mobile=False)

    def _devtools_url(self, timeout: float) -> str:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline and self.proc.poll() is None:
            m = re.search(r"DevTools listening on (ws://\S+)", self.log.read_text())
            if m:
                return m.group(1)
            time.sleep(0.05)
        raise RuntimeError(f"chromium did not print its DevTools address: "
                           f"{self.log.read_text()[-2000:]}")

    def _page_ws(self, browser_ws: str, timeout: float) -> str:
        with connect(browser_ws, open_timeout=timeout) as ws:
            ws.send(json.dumps({"id": 1, "method": "Target.getTargets"}))
            while True:
                msg = json.loads(ws.recv(timeout))
                if msg.get("id") == 1:
                    break
        pages = [t for t in msg["result"]["targetInfos"] if t["type"] == "page"]
        host = browser_ws.split("/devtools/")[0]
        return f"{host}/devtools/page/{pages[0]['targetId']}"

    def call(self, method: str, timeout: float = 60.0, **params: Any) -> dict[str, Any]:
        """Send one CDP command and return its result (events in between are skipped)."""
        i = next(self._ids)
        self.ws.send(json.dumps({"id": i, "method": method, "params": params}))
        deadline = time.monotonic() + timeout
        while True:
            msg = json.loads(self.ws.recv(max(0.1, deadline - time.monotonic())))
            if msg.get("id") == i:
                if "error" in msg:
                    raise RuntimeError(f"{method}: {msg['error']}")
                result: dict[str, Any] = msg.get("result", {})
                return result

    def evaluate(self, expression: str) -> Any:
        r = self.call("Runtime.evaluate", expression=expression, returnByValue=True)
        return r.get("result", {}).get("value")

    def click(self, x: float, y: float) -> None:
        """A left click at CSS pixel (x, y)."""
        for kind in ("mouseMoved", "mousePressed", "mouseReleased"):
            extra = {} if kind == "mouseMoved" else {"button": "left", "clickCount": 1}
            self.call("Input.dispatchMouseEvent", type=kind, x=x, y=y, **extra)

    def screenshot(self, path: Path) -> None:
        data = self.call("Page.captureScreenshot", format="png")["data"]
        path.write_bytes(base64.b64decode(data))

    def close(self) -> None:
        try:
            self.ws.close()
        finally:
            self.proc.kill()
            self.proc.wait(10.0)
