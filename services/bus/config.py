"""Typed settings of a bus session (no zenoh import: built at the edge, passed in)."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator

from schemas.arrays import DEFAULT_MAX_ARRAY_BYTES
from schemas.keys import DEFAULT_NAMESPACE

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
"""Where the supervisor's embedded Zenoh router listens and services connect."""


class BusConfig(BaseModel):
    """How a service joins the bus."""

    model_config = ConfigDict(extra="forbid")

    mode: Literal["client", "peer", "router"] = Field(
        "client", description="zenoh session mode; the supervisor runs the one router"
    )
    connect: list[str] = Field(
        default_factory=lambda: [DEFAULT_ENDPOINT], description="zenoh endpoints to connect to"
    )
    listen: list[str] = Field(default_factory=list, description="zenoh endpoints to listen on")
    namespace: str = Field(DEFAULT_NAMESPACE, description="key prefix of every topic")
    multicast_scouting: bool = Field(
        False, description="zenoh multicast discovery; off: it would leave loopback"
    )
    lease_ms: int = Field(
        1000,
        ge=100,
        le=60_000,
        description="transport lease, ms: a frozen process's liveliness token disappears "
        "after about this long (zenoh's default is 10 s)",
    )
    keep_alive: int = Field(4, ge=1, le=32, description="keep-alives sent per lease")
    max_array_bytes: int = Field(
        DEFAULT_MAX_ARRAY_BYTES, gt=0, description="largest array accepted from the wire, bytes"
    )
    user: str | None = Field(None, description="zenoh usrpwd authentication user")
    password: str | None = Field(None, description="zenoh usrpwd authentication password")

    @field_validator("connect", "listen")
    @classmethod
    def _endpoints(cls, v: list[str]) -> list[str]:
        for ep in v:
            proto, sep, addr = ep.partition("/")
            if not sep or proto not in {"tcp", "udp", "tls", "quic", "unixsock-stream", "ws"}:
                raise ValueError(f"endpoint {ep!r} is not '<proto>/<address>'")
            if not addr:
                raise ValueError(f"endpoint {ep!r} has no address")
        return v


class RouterConfig(BaseModel):
    """The embedded zenoh router that every service connects to (run by the supervisor)."""

    model_config = ConfigDict(extra="forbid")

    listen: list[str] = Field(
        default_factory=lambda: [DEFAULT_ENDPOINT], description="endpoints to listen on"
    )
    lease_ms: int = Field(1000, ge=100, le=60_000, description="transport lease, ms")
    keep_alive: int = Field(4, ge=1, le=32, description="keep-alives sent per lease")

    @field_validator("listen")
    @classmethod
    def _endpoints(cls, v: list[str]) -> list[str]:
        return BusConfig._endpoints(v)
