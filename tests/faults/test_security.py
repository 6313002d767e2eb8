"""Forged commands (issue 9): what listens where, and who may publish.

* By default every listener of the stack (the supervisor's Zenoh router and HTTP API,
  the dashboard, anything a service opens) is bound to loopback: read from the kernel's
  socket tables for every process of the shipped default stack.
* With user/password authentication on (``[router] users_file``), a session without
  credentials, or with a wrong password, cannot open on the router, and a service bus
  opened without them publishes VelocityCommands that never reach the simulator; the
  stack's own services (given ``--user``/``--password-file`` by the supervisor) and an
  authenticated session work, and no password appears on a command line.
* Access control on the router: only the controller's user may put on
  ``semnav/controller/cmd_vel``.
* TLS: with a self-signed CA made by ``openssl``, a session that verifies the router's
  certificate talks; one without the CA, or speaking plain TCP, cannot connect.
"""

from __future__ import annotations

import ipaddress
import json
import shutil
import socket
import subprocess
from collections.abc import Iterator
from pathlib import Path
from typing import Any, TypedDict

import httpx
import pytest
import zenoh

from schemas.codec import encode
from schemas.keys import CMD_VEL
from schemas.messages import VelocityCommand
from services.bus import Bus, BusConfig, open_bus
from services.bus.config import RouterConfig
from services.bus.zenoh_bus import Router, zenoh_config
from services.foundation.stack import COMPOSE_DIR, parse_stack
from services.supervisor.node import Supervisor
from tests.conftest import Procs
from tests.schemas.samples import velocity_command
from tests.util import free_port, stack_ready, wait_for

# -- listening sockets -------------------------------------------------------------------

TCP_LISTEN = "0A"
UDP_UNCONNECTED = "07"


def _addr(hex_addr: str) -> str:
    ip_hex, port_hex = hex_addr.split(":")
    raw = bytes.fromhex(ip_hex)
    if len(raw) == 4:
        ip = socket.inet_ntop(socket.AF_INET, raw[::-1])
    else:  # four little-endian 32-bit words
        words = b"".join(raw[i : i + 4][::-1] for i in range(0, 16, 4))
        ip = socket.inet_ntop(socket.AF_INET6, words)
    return f"{ip}:{int(port_hex, 16)}"


def socket_table(pid: int) -> dict[int, tuple[str, str, str, str]]:
    """inode -> (protocol, local address, state, remote address) from the process's
    network namespace."""
    out: dict[int, tuple[str, str, str, str]] = {}
    for proto in ("tcp", "tcp6", "udp", "udp6"):
        lines = Path(f"/proc/{pid}/net/{proto}").read_text().splitlines()[1:]
        for line in lines:
            f = line.split()
            out[int(f[9])] = (proto, _addr(f[1]), f[3], _addr(f[2]))
    return out


def open_sockets(pid: int) -> list[tuple[str, str, str, str]]:
    """(protocol, local address, state, remote address) of every TCP or UDP socket ``pid``
    has open (its unix and netlink sockets are left out)."""
    table = socket_table(pid)
    found = []
    for fd in Path(f"/proc/{pid}/fd").iterdir():
        try:
            target = fd.readlink().name
        except OSError:
            continue  # closed meanwhile
        if target.startswith("socket:[") and (entry := table.get(int(target[8:-1]))):
            found.append(entry)
    return found


def listeners(pid: int) -> list[tuple[str, str]]:
    """(protocol, local address) of every socket ``pid`` listens on: TCP in LISTEN,
    UDP bound but not connected."""
    return [
        (proto, addr)
        for proto, addr, state, _ in open_sockets(pid)
        if (proto.startswith("tcp") and state == TCP_LISTEN)
        or (proto.startswith("udp") and state == UDP_UNCONNECTED)
    ]


def is_loopback(addr: str) -> bool:
    host = addr.rsplit(":", 1)[0]
    return ipaddress.ip_address(host).is_loopback


def test_socket_table_parsing_sees_a_wildcard_listener() -> None:
    """The detector itself: a socket on 0.0.0.0 is seen and is not loopback."""
    import os

    with socket.socket() as s:
        s.bind(("0.0.0.0", 0))
        s.listen()
        port = s.getsockname()[1]
        mine = listeners(os.getpid())
        assert ("tcp", f"0.0.0.0:{port}") in mine
        assert not is_loopback(f"0.0.0.0:{port}") and is_loopback(f"127.0.0.1:{port}")


def default_stack_text(tmp_path: Path, router: int, api: int, dashboard: int) -> str:
    """The shipped default stack with free ports and a temporary snapshot path."""
    text = (COMPOSE_DIR / "default.toml").read_text()
    for old, new in [
        ('listen = ["tcp/127.0.0.1:7447"]', f'listen = ["tcp/127.0.0.1:{router}"]'),
        ("port = 7450", f"port = {api}"),
        (
            'snapshot_path = "var/mapper/default.snapshot"',
            f'snapshot_path = "{tmp_path / "mapper.snapshot"}"',
        ),
        ('name = "dashboard"', f'name = "dashboard"\nset = {{ port = {dashboard} }}'),
    ]:
        assert text.count(old) == 1, f"compose/default.toml changed: {old!r}"
        text = text.replace(old, new)
    return text


def test_the_default_stack_listens_on_loopback_only(tmp_path: Path, procs: Procs) -> None:
    router, api, dash = free_port(), free_port(), free_port()
    path = tmp_path / "stack.toml"
    path.write_text(default_stack_text(tmp_path, router, api, dash))
    stack = parse_stack(path.read_text(), str(path), tmp_path)
    assert {s.name for s in stack.services} >= {"simulator", "controller", "dashboard"}
    sup = procs.supervisor(path, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    base = f"http://127.0.0.1:{api}"
    wait_for(lambda: stack_ready(base), 180.0, "the default stack to come up")
    rows = httpx.get(base + "/services", timeout=5.0).json()
    assert all(r["alive"] for r in rows), rows
    pids = {"supervisor": sup.pid} | {r["name"]: r["pid"] for r in rows}
    # the dashboard's web server comes up after its bus: wait for its port
    wait_for(
        lambda: any(a.endswith(f":{dash}") for _, a in listeners(pids["dashboard"])),
        60.0,
        "the dashboard's listener",
    )
    found = {name: listeners(pid) for name, pid in pids.items()}
    print("listeners:", found)
    every = [(name, proto, addr) for name, socks in found.items() for proto, addr in socks]
    assert [x for x in every if not is_loopback(x[2])] == []
    # and the ones that must exist do, where they should
    assert ("tcp", f"127.0.0.1:{router}") in found["supervisor"]
    assert ("tcp", f"127.0.0.1:{api}") in found["supervisor"]
    assert any(a.endswith(f":{dash}") for _, a in found["dashboard"])
    # nothing else of the pipeline listens at all (clients only)
    for name in ("simulator", "perception", "mapper", "cbf", "planner", "controller"):
        assert found[name] == [], name


# -- user/password authentication ---------------------------------------------------------


class Credentials(TypedDict, total=False):
    """What a session presents to the router: ``BusConfig``'s user and password."""

    user: str
    password: str


USERS = {"semnav": "stack-secret-1", "controller": "ctl-secret-2", "dashboard": "dash-secret-3"}


@pytest.fixture
def users_file(tmp_path: Path) -> Path:
    path = tmp_path / "users.txt"
    path.write_text("".join(f"{u}:{p}\n" for u, p in USERS.items()))
    path.chmod(0o600)
    return path


def password_file(tmp_path: Path, user: str) -> Path:
    path = tmp_path / f"{user}.password"
    path.write_text(USERS[user] + "\n")
    path.chmod(0o600)
    return path


def strict_open(config: BusConfig) -> zenoh.Session:
    """Open a session that gives up (raises) instead of retrying the router forever."""
    conf = zenoh_config(config)
    conf.insert_json5("connect/timeout_ms", "3000")
    conf.insert_json5("connect/exit_on_failure", "true")
    return zenoh.open(conf)


def test_without_credentials_a_session_cannot_open(tmp_path: Path, users_file: Path) -> None:
    ep = f"tcp/127.0.0.1:{free_port()}"
    router = Router(RouterConfig(listen=[ep], users_file=users_file))
    try:
        wrong: list[Credentials] = [
            {},
            {"user": "semnav", "password": "wrong"},
            {"user": "nobody", "password": "x"},
        ]
        for kw in wrong:
            with pytest.raises(zenoh.ZError):
                strict_open(BusConfig(connect=[ep], **kw))
        ok = strict_open(BusConfig(connect=[ep], user="semnav", password=USERS["semnav"]))
        ok.close()  # type: ignore[no-untyped-call]
    finally:
        router.close()


AUTH_STACK = """
name = "auth"
[router]
listen = ["tcp/127.0.0.1:{router}"]
users_file = "users.txt"
user = "semnav"
password_file = "semnav.password"
[api]
port = {api}
[[services]]
name = "simulator"
set = {{ scenario = "corridor", clock = "realtime", "camera.width" = 64, "camera.height" = 48 }}
"""


def sim_counters(base: str) -> tuple[int, dict[str, int]] | None:
    st = httpx.get(base + "/services/simulator", timeout=5.0).json()["last_status"]
    if st is None:
        return None
    return int(st["wall_time"] * 1000), st["counters"]


def test_with_authentication_forged_commands_never_reach_the_simulator(
    tmp_path: Path, users_file: Path, procs: Procs
) -> None:
    router, api = free_port(), free_port()
    password_file(tmp_path, "semnav")
    ep = f"tcp/127.0.0.1:{router}"
    (tmp_path / "stack.toml").write_text(AUTH_STACK.format(router=router, api=api))
    sup = procs.supervisor(tmp_path / "stack.toml")
    base = f"http://127.0.0.1:{api}"

    def up() -> bool:
        try:
            r = httpx.get(base + "/services/simulator", timeout=2.0).json()
            return bool(r["alive"] and r["last_status"])
        except httpx.HTTPError:
            return False

    # the simulator (given --user/--password-file) and the supervisor's bus authenticated
    wait_for(up, 90.0, "the authenticated simulator")
    sim_pid = httpx.get(base + "/services/simulator", timeout=5.0).json()["pid"]
    for pid in (sup.pid, sim_pid):
        cmdline = Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode()
        assert all(p not in cmdline for p in USERS.values()), cmdline
    assert "--password-file" in Path(f"/proc/{sim_pid}/cmdline").read_text()

    cmd = velocity_command(0.3, solve_ms=1.0, h=0.5, pose_seq=0, grid_seq=0, frame_seq=0)
    forged = 0
    # sessions without credentials, or with a guessed password: a client cannot open at
    # all (test above); a peer opens on its own but no link to the router is admitted,
    # so its valid-looking commands go nowhere
    guessed: list[Credentials] = [{}, {"user": "semnav", "password": "guessed"}]
    for kw in guessed:
        conf = zenoh_config(BusConfig(mode="peer", connect=[ep], **kw))
        conf.insert_json5("connect/timeout_ms", "0")  # do not wait for the refused link
        forger = zenoh.open(conf)
        try:
            for _ in range(100):
                forger.put("semnav/controller/cmd_vel", encode(cmd))
                forged += 1
        finally:
            forger.close()  # type: ignore[no-untyped-call]
    # two heartbeats later the simulator has still received no command
    t0 = wait_for(lambda: sim_counters(base), 10.0, "a simulator status")[0]

    def two_heartbeats_later() -> tuple[int, dict[str, int]] | None:
        c = sim_counters(base)
        return c if c and c[0] > t0 + 1500 else None

    _, counters = wait_for(two_heartbeats_later, 10.0, "two more simulator heartbeats")
    assert forged == 200
    assert counters.get("received.controller/cmd_vel", 0) == 0, counters

    # the same command from an authenticated session arrives
    good = open_bus(
        "controller-test", BusConfig(connect=[ep], user="semnav", password=USERS["semnav"])
    )
    try:
        pub = good.publisher(CMD_VEL)

        def received() -> int:
            pub.put(cmd)
            c = sim_counters(base)
            return 0 if c is None else c[1].get("received.controller/cmd_vel", 0)

        assert wait_for(received, 15.0, "the authenticated command at the simulator", 0.1) > 0
    finally:
        good.close()
    rows = httpx.get(base + "/services", timeout=5.0).json()
    assert all(r["restarts"] == 0 and r["alive"] for r in rows), rows


def test_the_supervisor_passes_file_names_never_secrets(tmp_path: Path) -> None:
    pw = password_file(tmp_path, "semnav")
    stack = parse_stack(AUTH_STACK.format(router=7001, api=7002), "auth", tmp_path)
    cmd = Supervisor(stack).command(stack.service("simulator"))
    assert cmd[cmd.index("--user") + 1] == "semnav"
    assert Path(cmd[cmd.index("--password-file") + 1]) == pw.resolve()
    assert USERS["semnav"] not in " ".join(cmd)
    conf = stack.router.client_config("semnav", ["tcp/127.0.0.1:7001"])
    assert conf.password == USERS["semnav"] and USERS["semnav"] not in repr(conf)
    assert stack.router.users_file == (tmp_path / "users.txt").resolve()


def test_services_read_the_password_from_a_file(tmp_path: Path) -> None:
    from services.runtime import SettingsError, argument_parser, bus_config

    pw = password_file(tmp_path, "controller")
    args = argument_parser("x", "").parse_args(["--user", "controller", "--password-file", str(pw)])
    conf = bus_config(args)
    assert (conf.user, conf.password) == ("controller", USERS["controller"])
    with pytest.raises(SettingsError, match="--password-file"):
        bus_config(argument_parser("x", "").parse_args(["--user", "controller"]))


# -- access control ------------------------------------------------------------------------


def cmd_vel_acl(allowed: str, others: list[str]) -> dict[str, Any]:
    """Only ``allowed`` may put on the command key; ``others`` are denied it."""
    return {
        "enabled": True,
        "default_permission": "allow",
        "rules": [
            {
                "id": "no-cmd-vel",
                "permission": "deny",
                "flows": ["ingress"],
                "messages": ["put"],
                "key_exprs": ["semnav/controller/cmd_vel"],
            }
        ],
        "subjects": [{"id": "not-the-controller", "usernames": others}],
        "policies": [{"rules": ["no-cmd-vel"], "subjects": ["not-the-controller"]}],
    }


def test_access_control_lets_only_the_controller_command(tmp_path: Path, users_file: Path) -> None:
    ep = f"tcp/127.0.0.1:{free_port()}"
    router = Router(
        RouterConfig(
            listen=[ep],
            users_file=users_file,
            access_control=cmd_vel_acl("controller", ["semnav", "dashboard"]),
        )
    )
    buses: list[Bus] = []

    def bus(name: str, user: str) -> Bus:
        b = open_bus(name, BusConfig(connect=[ep], user=user, password=USERS[user]))
        buses.append(b)
        return b

    try:
        sim = bus("simulator", "semnav")
        inbox = sim.queue(CMD_VEL, maxlen=100_000)
        got: list[str] = []
        cmd = velocity_command(0.1, solve_ms=1.0, pose_seq=0)
        ctl = bus("controller", "controller").publisher(CMD_VEL)
        dash = bus("dashboard", "dashboard").publisher(CMD_VEL)

        def both_put() -> bool:
            # the denied user's puts interleaved with the allowed user's, until both
            # have sent well past route propagation
            dash.put(cmd)
            ctl.put(cmd)
            got.extend(m.source for m in inbox.drain())
            return len(got) >= 20

        wait_for(both_put, 15.0, "the controller's commands")
        assert set(got) == {"controller"}, got
        assert dash.next_seq >= 20
    finally:
        for b in buses:
            b.close()
        router.close()


# -- TLS -------------------------------------------------------------------------------------


def make_certificates(d: Path) -> tuple[Path, Path, Path]:
    """A throw-away CA and a router certificate for localhost / 127.0.0.1 it signs."""

    def run(*args: str) -> None:
        subprocess.run(["openssl", *args], check=True, capture_output=True, cwd=d)

    run(
        "req",
        "-x509",
        "-newkey",
        "rsa:2048",
        "-nodes",
        "-days",
        "1",
        "-subj",
        "/CN=semnav-test-ca",
        "-keyout",
        "ca.key",
        "-out",
        "ca.pem",
    )
    run(
        "req",
        "-newkey",
        "rsa:2048",
        "-nodes",
        "-subj",
        "/CN=localhost",
        "-keyout",
        "router.key",
        "-out",
        "router.csr",
    )
    (d / "san.cnf").write_text("subjectAltName=DNS:localhost,IP:127.0.0.1\n")
    run(
        "x509",
        "-req",
        "-in",
        "router.csr",
        "-CA",
        "ca.pem",
        "-CAkey",
        "ca.key",
        "-CAcreateserial",
        "-days",
        "1",
        "-extfile",
        "san.cnf",
        "-out",
        "router.pem",
    )
    return d / "ca.pem", d / "router.pem", d / "router.key"


@pytest.fixture
def tls_router(tmp_path: Path, users_file: Path) -> Iterator[tuple[int, Path]]:
    if shutil.which("openssl") is None:
        pytest.skip("no openssl binary to make the test certificates")
    ca, cert, key = make_certificates(tmp_path)
    port = free_port()
    router = Router(
        RouterConfig(
            listen=[f"tls/127.0.0.1:{port}"],
            tls_certificate=cert,
            tls_private_key=key,
            users_file=users_file,
        )
    )
    yield port, ca
    router.close()


def test_tls_with_a_self_signed_ca(tls_router: tuple[int, Path]) -> None:
    port, ca = tls_router
    creds: Credentials = {"user": "semnav", "password": USERS["semnav"]}
    for host in ("127.0.0.1", "localhost"):
        ep = f"tls/{host}:{port}"
        a = open_bus("a", BusConfig(connect=[ep], tls_root_ca=ca, **creds))
        b = open_bus("b", BusConfig(connect=[ep], tls_root_ca=ca, **creds))
        try:
            box = b.latest(CMD_VEL)
            pub = a.publisher(CMD_VEL)

            def through(pub: Any = pub, box: Any = box) -> VelocityCommand | None:
                pub.put(velocity_command(0.2, solve_ms=1.0, pose_seq=0))
                got: VelocityCommand | None = box.take()
                return got

            msg = wait_for(through, 10.0, f"a message over {ep}")
            assert msg.vx == 0.2 and msg.source == "a"
        finally:
            a.close()
            b.close()
    # without the CA the router's certificate is not trusted; plain TCP is not TLS
    with pytest.raises(zenoh.ZError):
        strict_open(BusConfig(connect=[f"tls/localhost:{port}"], **creds))
    with pytest.raises(zenoh.ZError):
        strict_open(BusConfig(connect=[f"tcp/127.0.0.1:{port}"], **creds))


def test_router_config_carries_the_security_settings(tmp_path: Path, users_file: Path) -> None:
    from services.bus.zenoh_bus import router_config

    acl = cmd_vel_acl("controller", ["dashboard"])
    conf = router_config(
        RouterConfig(
            listen=["tls/127.0.0.1:7447"],
            users_file=users_file,
            tls_certificate=tmp_path / "c.pem",
            tls_private_key=tmp_path / "k.pem",
            access_control=acl,
        )
    )
    assert json.loads(conf.get_json("transport/auth/usrpwd/dictionary_file")) == str(users_file)
    assert json.loads(conf.get_json("transport/link/tls/listen_certificate")).endswith("c.pem")
    assert json.loads(conf.get_json("access_control/enabled")) is True
    with pytest.raises(ValueError, match="tls_certificate"):
        RouterConfig(listen=["tls/127.0.0.1:7447"])
    with pytest.raises(ValueError, match="password_file"):
        RouterConfig(user="semnav")
    with pytest.raises(ValueError, match="user and password"):
        BusConfig(user="semnav")


def test_the_documented_access_control_example_opens_a_router(
    tmp_path: Path, users_file: Path
) -> None:
    """docs/security.md's [router.access_control] block, as a stack file's, is accepted
    by zenoh and gives the policy tested above."""
    doc = (Path(__file__).resolve().parents[2] / "docs" / "security.md").read_text()
    blocks = [b.split("```")[0] for b in doc.split("```toml")[1:]]
    block = next(b for b in blocks if "[router.access_control]" in b)
    port = free_port()
    stack = parse_stack(
        f'[router]\nlisten = ["tcp/127.0.0.1:{port}"]\nusers_file = "{users_file}"\n' + block,
        "doc",
        tmp_path,
    )
    assert stack.router.access_control == cmd_vel_acl("controller", ["semnav", "dashboard"])
    Router(stack.router).close()
