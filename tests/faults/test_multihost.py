"""Multi-host (issue 9): one service on "another host", reached only through Zenoh.

The test makes a network namespace with its own loopback and one end of a veth pair
(a private /30, ``10.200.<n>.0/30``, that exists only between this machine's two
namespaces; no route leads anywhere else), makes the supervisor's router listen on the
host end as well as on loopback, and runs the cbf inside the namespace connected to
``tcp/10.200.<n>.1``. The rest of the loop runs under the supervisor as usual. The run
must reach the corridor goal without a collision, with every CbfGrid crossing the veth.

Skipped, with the reason, where iproute2 is missing or the sandbox refuses network
namespaces (no CAP_SYS_ADMIN / CAP_NET_ADMIN). Everything is torn down at teardown,
also on failure.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest

from services.runner.stack import available_services
from tests.conftest import Procs
from tests.faults.test_bad_input import LockstepStack, run_settings
from tests.faults.test_security import open_sockets
from tests.util import free_port, wait_for


@dataclass(frozen=True)
class NetNs:
    """A network namespace joined to this one by a veth pair."""

    name: str
    host_if: str
    ns_if: str
    host_ip: str
    ns_ip: str

    def exec_prefix(self) -> list[str]:
        return ["ip", "netns", "exec", self.name]


def ip(*args: str, ns: str | None = None) -> subprocess.CompletedProcess[str]:
    cmd = ["ip", "netns", "exec", ns, "ip", *args] if ns else ["ip", *args]
    return subprocess.run(cmd, capture_output=True, text=True, check=False)


@pytest.fixture
def netns() -> Iterator[NetNs]:
    if shutil.which("ip") is None:
        pytest.skip("iproute2 is not installed (apt-get install -y iproute2)")
    n = os.getpid() % 250 + 1
    ns = NetNs(
        name=f"semnav-test-{os.getpid()}",
        host_if=f"snv{os.getpid() % 100000}h",
        ns_if=f"snv{os.getpid() % 100000}n",
        host_ip=f"10.200.{n}.1",
        ns_ip=f"10.200.{n}.2",
    )
    made = ip("netns", "add", ns.name)
    if made.returncode != 0:
        pytest.skip(f"the sandbox refuses network namespaces: {made.stderr.strip()}")
    try:
        steps = [
            (("link", "add", ns.host_if, "type", "veth", "peer", "name", ns.ns_if), None),
            (("link", "set", ns.ns_if, "netns", ns.name), None),
            (("addr", "add", f"{ns.host_ip}/30", "dev", ns.host_if), None),
            (("link", "set", ns.host_if, "up"), None),
            (("addr", "add", f"{ns.ns_ip}/30", "dev", ns.ns_if), ns.name),
            (("link", "set", ns.ns_if, "up"), ns.name),
            (("link", "set", "lo", "up"), ns.name),
        ]
        for args, where in steps:
            r = ip(*args, ns=where)
            if r.returncode != 0:
                pytest.skip(f"the sandbox refuses 'ip {' '.join(args)}': {r.stderr.strip()}")
        yield ns
    finally:
        ip("link", "del", ns.host_if)  # deletes both ends of the pair
        ip("netns", "del", ns.name)
        assert ns.name not in ip("netns", "list").stdout


def test_a_service_in_another_network_namespace_closes_the_loop(
    tmp_path: Path, procs: Procs, netns: NetNs
) -> None:
    # the namespace sees only its loopback and its end of the veth, nothing else
    addrs = ip("-o", "-4", "addr", "show", ns=netns.name).stdout
    assert f"{netns.ns_ip}/30" in addrs and addrs.count("inet ") == 2, addrs
    assert "default" not in ip("route", "show", ns=netns.name).stdout

    remote_port = free_port()
    remote = f"tcp/{netns.host_ip}:{remote_port}"
    settings = run_settings(tmp_path)
    here = available_services() - {"cbf", "dashboard"}
    stack = LockstepStack(tmp_path, procs, settings, available=here, extra_listen=(remote,))
    cbf: subprocess.Popen[bytes] | None = None
    try:
        cbf = subprocess.Popen(
            [
                *netns.exec_prefix(),
                sys.executable,
                "-m",
                "services.cbf",
                "--connect",
                remote,
                "--set",
                f"mode={settings.map}",
            ],
            start_new_session=True,
            stdout=stack.log,
            stderr=stack.log,
        )
        procs.procs.append(cbf)
        wait_for(
            lambda: stack.statuses["cbf"].peek() is not None,
            60.0,
            "the namespaced cbf's status, through the router",
        )
        rows, end = stack.drive()
        assert end == "goal_reached", end
        assert rows[-1][5] == 0  # no collision
        # the grids the controller steered with came over the veth from the cbf
        assert stack.counter("cbf", "published") > 20
        assert stack.counter("controller", "received.cbf/grid") > 20
        # the cbf's one zenoh link: from its veth address to the router's
        links = [(local, remote_addr) for (_, local, _, remote_addr) in established(cbf.pid)]
        assert links and all(
            loc.startswith(netns.ns_ip + ":") and rem == f"{netns.host_ip}:{remote_port}"
            for loc, rem in links
        ), links
        print(f"multi-host: {len(rows)} frames, cbf links {links}")
    finally:
        if cbf is not None and cbf.poll() is None:  # before the namespace goes
            cbf.terminate()
            try:
                cbf.wait(timeout=10)
            except subprocess.TimeoutExpired:
                cbf.kill()
                cbf.wait()
        stack.close()


def established(pid: int) -> list[tuple[str, str, str, str]]:
    """(proto, local, state, remote) of the process's established TCP sockets."""
    return [s for s in open_sockets(pid) if s[0].startswith("tcp") and s[2] == "01"]
