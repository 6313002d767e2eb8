"""``semnav status`` and the actions as a user meets their errors: a refused query
parameter, a missing service, and a port where something else answers."""

from __future__ import annotations

import json
import threading
from collections.abc import Iterator
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from typing import Any, cast

import pytest

from services.cli import main
from services.foundation.stack_process import free_port
from services.supervisor.api import ApiServer
from services.supervisor.node import Supervisor
from tests.util import wait_for


class FakeSupervisor:
    """What the API's freeze and delay call, recorded; one service, ``cbf``."""

    def __init__(self) -> None:
        self.calls: list[tuple[Any, ...]] = []
        self.pid: int | None = 42

    def kill(self, name: str) -> None:
        self._known(name)
        self.calls.append(("kill", name))
        self.pid = None  # dead, waiting out its restart backoff

    def freeze(self, name: str, seconds: float | None) -> None:
        self._known(name)
        self.calls.append(("freeze", name, seconds))

    def delay(self, name: str, ms: int, seconds: float | None) -> None:
        self._known(name)
        self.calls.append(("delay", name, ms, seconds))

    def describe(self) -> list[dict[str, Any]]:
        state = "frozen" if self.pid is not None else "backoff"
        alive = self.pid is not None
        return [{"name": "cbf", "state": state, "alive": alive, "pid": self.pid, "restarts": 0}]

    def _known(self, name: str) -> None:
        if name != "cbf":
            raise KeyError(f"no service {name!r}")


@pytest.fixture
def api() -> Iterator[tuple[FakeSupervisor, str]]:
    """The supervisor's own HTTP API over a fake, on a free loopback port; (fake, its URL)."""
    fake = FakeSupervisor()
    port = free_port()
    server = ApiServer(cast(Supervisor, fake), "127.0.0.1", port)
    server.start()
    wait_for(lambda: server.server.started, 30.0, "the API")
    yield fake, f"http://127.0.0.1:{port}"
    server.stop()


@pytest.mark.parametrize(
    "argv",
    [["freeze", "cbf", "--seconds", "0"], ["delay", "cbf", "--ms", "50", "--seconds", "0"]],
)
def test_seconds_0_is_refused_by_name_not_taken_as_forever(
    api: tuple[FakeSupervisor, str], argv: list[str]
) -> None:
    sup, url = api
    with pytest.raises(SystemExit) as exc:
        main([*argv, "--api", url])
    assert exc.value.code == "semnav: seconds: Input should be greater than 0"
    assert sup.calls == []


def test_each_refused_parameter_is_one_line(api: tuple[FakeSupervisor, str]) -> None:
    sup, url = api
    with pytest.raises(SystemExit) as exc:
        main(["delay", "cbf", "--ms", "-1", "--seconds", "-2", "--api", url])
    assert exc.value.code == (
        "semnav: ms: Input should be greater than or equal to 0\n"
        "semnav: seconds: Input should be greater than 0"
    )
    assert sup.calls == []


def test_a_freeze_for_n_seconds_and_an_unknown_service(
    api: tuple[FakeSupervisor, str], capsys: pytest.CaptureFixture[str]
) -> None:
    sup, url = api
    assert main(["freeze", "cbf", "--seconds", "2.5", "--api", url]) == 0
    assert sup.calls == [("freeze", "cbf", 2.5)]
    assert capsys.readouterr().out == "cbf: frozen (pid 42, restarts 0)\n"
    assert main(["freeze", "cbf", "--api", url]) == 0  # no --seconds: until resumed
    assert sup.calls[-1] == ("freeze", "cbf", None)
    with pytest.raises(SystemExit) as exc:
        main(["freeze", "nosuch", "--api", url])
    assert exc.value.code == "semnav: no service 'nosuch'"


def test_a_killed_service_is_shown_without_a_pid(
    api: tuple[FakeSupervisor, str], capsys: pytest.CaptureFixture[str]
) -> None:
    sup, url = api
    assert main(["kill", "cbf", "--api", url]) == 0
    assert sup.calls == [("kill", "cbf")]
    assert capsys.readouterr().out == "cbf: backoff (pid -, restarts 0)\n"


class _Other(BaseHTTPRequestHandler):
    """Something that is not the supervisor: answers every GET with ``body``."""

    body = b""

    def do_GET(self) -> None:
        self.send_response(200)
        self.send_header("Content-Length", str(len(self.body)))
        self.end_headers()
        self.wfile.write(self.body)

    def log_message(self, *_: Any) -> None:
        """No request log on stderr."""


@pytest.fixture
def other() -> Iterator[ThreadingHTTPServer]:
    server = ThreadingHTTPServer(("127.0.0.1", 0), _Other)  # listening from here on
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    yield server
    server.shutdown()
    server.server_close()
    thread.join()


@pytest.mark.parametrize(
    ("body", "reason"),
    [
        (b"<html>not here</html>", "answered HTTP 200 without JSON"),
        (b'{"ok": true}', "did not answer service rows"),
        (b'[{"name": "x"}]', "did not answer service rows"),
    ],
)
def test_status_against_something_else_says_so(
    other: ThreadingHTTPServer, monkeypatch: pytest.MonkeyPatch, body: bytes, reason: str
) -> None:
    monkeypatch.setattr(_Other, "body", body)
    url = f"http://127.0.0.1:{other.server_address[1]}"
    with pytest.raises(SystemExit) as exc:
        main(["status", "--api", url])
    assert exc.value.code == f"semnav: {url}/services {reason}; is that the supervisor's API?"


def _row(name: str, last_status: dict[str, Any] | None) -> dict[str, Any]:
    return {"name": name, "state": "running", "alive": True, "pid": 7, "restarts": 0} | {
        "last_status": last_status
    }


def test_status_shows_each_status_age_and_an_old_ones_rate_as_stale(
    other: ThreadingHTTPServer, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    fresh = {"rate_hz": 9.8, "age": 0.4, "counters": {"rejected": 2}, "last_error": None}
    old = {"rate_hz": 4.0, "age": 12.25, "counters": {}, "last_error": "frame: stale"}
    rows = [_row("cbf", fresh), _row("mapper", old), _row("ping", None)]
    monkeypatch.setattr(_Other, "body", json.dumps(rows).encode())
    assert main(["status", "--api", f"http://127.0.0.1:{other.server_address[1]}"]) == 0
    header, cbf, mapper, ping = capsys.readouterr().out.splitlines()
    assert header.split()[5:] == ["rate", "Hz", "age", "s", "rejected", "last", "error"]
    assert cbf.split()[5:] == ["9.8", "0.4", "2"]
    # 12 s without a heartbeat: the 4 Hz it last reported is not its rate now
    assert mapper.split()[5:] == ["stale", "12.2", "0", "frame:", "stale"]
    assert ping.split()[5:] == ["-", "-", "0"]
