"""Typed settings of a bus session and of the router (no zenoh import: built at the edge).

Security settings map onto Zenoh 1.x's own configuration (see ``docs/security.md``):

* user/password authentication (``transport/auth/usrpwd``): the router checks every
  session against a dictionary file of ``user:password`` lines; a session presents
  ``user`` and ``password``;
* TLS (``transport/link/tls``): the router listens on ``tls/<host>:<port>`` with a
  certificate and private key; sessions verify it against a root CA certificate;
* access control (``access_control``): rules, subjects and policies, passed to the
  router as given.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any, Literal, Self

from pydantic import AfterValidator, BaseModel, ConfigDict, Field, model_validator

from schemas.arrays import DEFAULT_MAX_ARRAY_BYTES
from schemas.keys import DEFAULT_NAMESPACE

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
"""Where the supervisor's embedded Zenoh router listens and services connect."""

PROTOCOLS = frozenset({"tcp", "udp", "tls", "quic", "unixsock-stream", "ws"})

LeaseMs = Annotated[int, Field(ge=100, le=60_000)]
"""A zenoh transport lease, ms (a session's and the router's)."""
KeepAlive = Annotated[int, Field(ge=1, le=32, description="keep-alives sent per lease")]
"""Keep-alives per lease (a session's and the router's)."""


class BusConfigError(ValueError):
    """Bus or router settings that cannot be used; the message names the field."""


def read_password(path: Path) -> str:
    """The password in ``path``: its first line without the line break.

    Passwords travel in files (mode 0600), never on a command line where ``ps`` shows
    them.
    """
    try:
        text = Path(path).read_text()
    except OSError as exc:
        raise BusConfigError(f"password_file {path}: {exc.strerror}") from None
    lines = text.splitlines()
    if not lines or not lines[0]:
        raise BusConfigError(f"password_file {path}: empty")
    return lines[0]


def check_endpoints(v: list[str]) -> list[str]:
    """``v`` if every endpoint is ``<protocol>/<address>`` of a known protocol, else ValueError."""
    for ep in v:
        proto, sep, addr = ep.partition("/")
        if not sep or proto not in PROTOCOLS:
            raise ValueError(f"endpoint {ep!r} is not '<proto>/<address>'")
        if not addr:
            raise ValueError(f"endpoint {ep!r} has no address")
    return v


Endpoints = Annotated[list[str], AfterValidator(check_endpoints)]
"""Zenoh endpoints, each ``<protocol>/<address>`` of a known protocol."""


def _both_or_neither(model: BaseModel, first: str, second: str) -> None:
    """Refuse ``model`` when exactly one of the optional fields ``first``, ``second`` is set."""
    if (getattr(model, first) is None) != (getattr(model, second) is None):
        raise ValueError(f"{first} and {second}: give both or neither")


class BusConfig(BaseModel):
    """How a service joins the bus."""

    model_config = ConfigDict(extra="forbid", use_attribute_docstrings=True)

    mode: Literal["client", "peer", "router"] = "client"
    """zenoh session mode; the supervisor runs the one router"""
    connect: Endpoints = Field(default_factory=lambda: [DEFAULT_ENDPOINT])
    """zenoh endpoints to connect to"""
    listen: Endpoints = Field(default_factory=list)
    """zenoh endpoints to listen on"""
    namespace: str = DEFAULT_NAMESPACE
    """key prefix of every topic"""
    multicast_scouting: bool = False
    """zenoh multicast discovery; off: it would leave loopback"""
    lease_ms: LeaseMs = 1000
    """transport lease, ms: a frozen process's liveliness token disappears after about this long
    (zenoh's default is 10 s)"""
    keep_alive: KeepAlive = 4
    shared_memory: bool = True
    """let zenoh hand large payloads to processes on the same host through shared memory (no effect
    across hosts; off, a 1.2 MB frame hop over loopback TCP takes several times longer)"""
    shm_pool_mb: int = Field(32, ge=0, le=4096)
    """with shared_memory: this bus's own shared-memory pool, MB, into which payloads of at least
    shm_min_bytes are written once and handed to zenoh without a further copy (created on the first
    such payload; 0 = off: zenoh then copies each payload into its own pool)"""
    shm_min_bytes: int = Field(64 * 1024, ge=0)
    """smallest payload written to this bus's pool, bytes"""
    max_array_bytes: int = Field(DEFAULT_MAX_ARRAY_BYTES, gt=0)
    """largest array accepted from the wire, bytes"""
    user: str | None = Field(None, min_length=1)
    """zenoh usrpwd authentication user (needs password)"""
    password: str | None = Field(None, min_length=1, repr=False)
    """zenoh usrpwd authentication password (needs user); never printed"""
    tls_root_ca: Path | None = None
    """CA certificate (PEM) that verifies the router's TLS certificate on tls/ endpoints"""

    @model_validator(mode="after")
    def _credentials(self) -> Self:
        _both_or_neither(self, "user", "password")
        return self


class RouterConfig(BaseModel):
    """The embedded zenoh router that every service connects to (run by the supervisor).

    Besides the router's own settings it names the credentials its clients use
    (``user``, ``password_file``, ``tls_root_ca``): the supervisor joins with them and
    passes them to every service it starts (``--user``, ``--password-file``,
    ``--tls-root-ca``). Relative paths are resolved against the stack file's folder.
    """

    model_config = ConfigDict(extra="forbid", use_attribute_docstrings=True)

    listen: Endpoints = Field(default_factory=lambda: [DEFAULT_ENDPOINT])
    """endpoints to listen on"""
    lease_ms: LeaseMs = 1000
    """transport lease, ms"""
    keep_alive: KeepAlive = 4
    users_file: Path | None = None
    """zenoh usrpwd dictionary file of 'user:password' lines; when set, a session without valid
    credentials cannot open"""
    user: str | None = Field(None, min_length=1)
    """user the supervisor and its services authenticate as"""
    password_file: Path | None = None
    """file whose first line is that user's password"""
    tls_certificate: Path | None = None
    """router's TLS certificate (PEM) for its tls/ endpoints"""
    tls_private_key: Path | None = None
    """router's TLS private key (PEM) for its tls/ endpoints"""
    tls_root_ca: Path | None = None
    """CA certificate (PEM) the supervisor's services verify the router with"""
    access_control: dict[str, Any] | None = None
    """zenoh access_control table (enabled, default_permission, rules, subjects, policies), given to
    the router as is"""

    @model_validator(mode="after")
    def _pairs(self) -> Self:
        _both_or_neither(self, "user", "password_file")
        _both_or_neither(self, "tls_certificate", "tls_private_key")
        uses_tls = any(ep.startswith("tls/") for ep in self.listen)
        if uses_tls and self.tls_certificate is None:
            raise ValueError("listen: tls/ endpoints need tls_certificate and tls_private_key")
        return self

    def with_base(self, base: Path) -> Self:
        """A copy with every relative file path made absolute against ``base``."""
        update: dict[str, Path] = {}
        for name in (
            "users_file",
            "password_file",
            "tls_certificate",
            "tls_private_key",
            "tls_root_ca",
        ):
            p = getattr(self, name)
            if p is not None and not p.is_absolute():
                update[name] = (base / p).resolve()
        return self.model_copy(update=update)

    def client_endpoints(self) -> list[str]:
        """Where a client on this machine connects.

        Where a client on this machine connects: the listen endpoints, with a wildcard
        address (``0.0.0.0``, ``[::]``) replaced by loopback.
        """
        out = []
        for ep in self.listen:
            proto, _, addr = ep.partition("/")
            host, _, port = addr.rpartition(":")
            if host in ("0.0.0.0", "[::]"):
                host = "127.0.0.1"
            out.append(f"{proto}/{host}:{port}")
        return out

    def client_args(self) -> list[str]:
        """Command-line options that give a service this router's client credentials."""
        args: list[str] = []
        if self.user is not None and self.password_file is not None:
            args += ["--user", self.user, "--password-file", str(self.password_file)]
        if self.tls_root_ca is not None:
            args += ["--tls-root-ca", str(self.tls_root_ca)]
        return args

    def client_config(self, namespace: str, connect: list[str] | None = None) -> BusConfig:
        """The BusConfig of a client of this router (reads the password file)."""
        return BusConfig(
            connect=self.client_endpoints() if connect is None else connect,
            namespace=namespace,
            lease_ms=self.lease_ms,
            keep_alive=self.keep_alive,
            user=self.user,
            password=None if self.password_file is None else read_password(self.password_file),
            tls_root_ca=self.tls_root_ca,
        )
