"""A stack that cannot open its API port or its router's endpoint does not start: the
supervisor says which port on one line and exits non-zero before any service starts."""

from __future__ import annotations

import socket
import subprocess
from collections.abc import Iterator
from pathlib import Path

import pytest

from services.foundation.stack import parse_stack
from services.supervisor.api import ApiServer
from services.supervisor.node import StartError, Supervisor
from tests.conftest import Procs
from tests.util import free_port

STACK = """
name = "taken"
[router]
listen = ["tcp/127.0.0.1:{router}"]
[api]
port = {api}
[[services]]
name = "ping"
module = "services.ping"
restart = "never"
"""


@pytest.fixture
def taken() -> Iterator[int]:
    """A loopback port that something listens on."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        yield int(s.getsockname()[1])


def supervise(tmp_path: Path, procs: Procs, router: int, api: int) -> tuple[int, str, str]:
    """Run the supervisor on the ping stack until it exits: its code, stdout, stderr."""
    path = tmp_path / "stack.toml"
    path.write_text(STACK.format(router=router, api=api))
    sup = procs.start(
        "-m",
        "services.supervisor",
        "--stack",
        str(path),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )
    out, err = sup.communicate(timeout=60.0)
    return sup.returncode, out.decode(), err.decode()


def test_a_taken_api_port_stops_the_start_before_any_service(
    tmp_path: Path, procs: Procs, taken: int
) -> None:
    rc, out, err = supervise(tmp_path, procs, free_port(), taken)
    assert rc == 1
    assert err.splitlines()[-1] == (
        f"semnav: cannot serve the API on 127.0.0.1:{taken}: Address already in use "
        "(--api-port picks another port)"
    )
    assert "started ping" not in err and "Traceback" not in err
    assert "Ctrl-C stops everything" not in out  # no banner naming an API that is not there


def test_a_taken_router_port_is_one_line_naming_the_endpoint(
    tmp_path: Path, procs: Procs, taken: int
) -> None:
    rc, out, err = supervise(tmp_path, procs, taken, free_port())
    assert rc == 1
    last = err.splitlines()[-1]
    assert last.startswith("semnav: cannot open the router: ")
    assert f"tcp/127.0.0.1:{taken}" in last and "Address already in use" in last
    assert ".rs:" not in last
    assert "started ping" not in err and "Traceback" not in err
    assert "Ctrl-C stops everything" not in out


def test_the_api_server_binds_when_made(taken: int) -> None:
    sup = Supervisor(parse_stack(STACK.format(router=free_port(), api=taken)))
    with pytest.raises(StartError, match=f"^cannot serve the API on 127.0.0.1:{taken}: "):
        ApiServer(sup, "127.0.0.1", taken)
    api = ApiServer(sup, "127.0.0.1", 0)  # the OS's pick: what it listens on
    try:
        assert api.port != 0 and api.socket.getsockname() == ("127.0.0.1", api.port)
    finally:
        api.stop()
