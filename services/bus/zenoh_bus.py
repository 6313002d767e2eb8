"""The Zenoh transport: the only module of semnav that imports zenoh."""

from __future__ import annotations

import json
import logging
from collections.abc import Callable
from typing import Any

import zenoh
import zenoh.ext
import zenoh.shm

from services.bus.config import BusConfig, RouterConfig
from services.bus.core import Bus
from services.bus.publisher import RawSink

log = logging.getLogger("semnav.bus")


def zenoh_config(config: BusConfig) -> zenoh.Config:
    """Build the zenoh.Config of a session from typed settings (once, at the edge)."""
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(config.mode))
    conf.insert_json5("scouting/multicast/enabled", json.dumps(config.multicast_scouting))
    conf.insert_json5("connect/endpoints", json.dumps(config.connect))
    conf.insert_json5("listen/endpoints", json.dumps(config.listen))
    conf.insert_json5("transport/link/tx/lease", str(config.lease_ms))
    conf.insert_json5("transport/link/tx/keep_alive", str(config.keep_alive))
    conf.insert_json5("transport/shared_memory/enabled", json.dumps(config.shared_memory))
    # latched topics use zenoh's AdvancedPublisher, whose cache orders samples by timestamp
    conf.insert_json5("timestamping/enabled", "true")
    if config.mode != "router":
        # keep retrying the router instead of exiting, so a service can start first
        conf.insert_json5("connect/timeout_ms", "-1")
        conf.insert_json5("connect/exit_on_failure", "false")
    if config.user is not None and config.password is not None:
        conf.insert_json5("transport/auth/usrpwd/user", json.dumps(config.user))
        conf.insert_json5("transport/auth/usrpwd/password", json.dumps(config.password))
    if config.tls_root_ca is not None:
        conf.insert_json5(
            "transport/link/tls/root_ca_certificate", json.dumps(str(config.tls_root_ca))
        )
    return conf


PUBLISHER_QOS: dict[str, Any] = {
    "congestion_control": zenoh.CongestionControl.BLOCK,
    "express": True,
    "reliability": zenoh.Reliability.RELIABLE,
}
"""Every publisher's QoS, latched or not: reliable, sent at once (no batching), and a full
queue blocks the put instead of dropping the sample."""


class ZenohBus(Bus):
    """A service's bus over one zenoh session."""

    def __init__(self, service: str, config: BusConfig) -> None:
        super().__init__(service, config)
        self.session = zenoh.open(zenoh_config(config))
        self._entities: list[Any] = []
        self._publishers: dict[str, zenoh.Publisher] = {}
        self._shm: Any = None
        self._shm_policy: Any = None
        self._shm_failed = False

    def _declare_publisher(self, key: str, latched: bool = False) -> RawSink:
        pub: Any
        if latched:
            # keeps its last sample and announces itself, so that late subscribers (and
            # subscribers that see it late) query it: zenoh-ext's AdvancedPublisher
            pub = zenoh.ext.declare_advanced_publisher(
                self.session,
                key,
                **PUBLISHER_QOS,
                cache=zenoh.ext.CacheConfig(1),
                publisher_detection=True,
            )
        else:
            pub = self.session.declare_publisher(key, **PUBLISHER_QOS)
        self._entities.append(pub)
        self._publishers[key] = pub

        def undeclare() -> None:
            self._drop(pub)
            if self._publishers.get(key) is pub:
                del self._publishers[key]

        self._own(undeclare)

        def sink(payload: bytes | bytearray) -> None:
            pub.put(self._shm_payload(payload))

        return sink

    def _matching(self, key: str) -> bool | None:
        pub = self._publishers.get(key)
        if pub is None:
            return None
        status = getattr(pub, "matching_status", None)  # a MatchingStatus at runtime
        if status is None:  # an AdvancedPublisher (latched) does not say
            return None
        return bool(getattr(status, "matching", status))

    def _shm_payload(self, payload: bytes | bytearray) -> Any:
        """The bytes to put for ``payload``: in shared memory when large.

        ``payload`` written into this bus's shared-memory pool when it is large (one
        copy, and zenoh passes the buffer on as it is), else ``payload`` itself (zenoh
        copies it, and into its own pool when large). A full pool falls back to the
        latter: a slow subscriber never blocks the publisher here.
        """
        cfg = self.config
        if (
            not cfg.shared_memory
            or cfg.shm_pool_mb == 0
            or len(payload) < max(cfg.shm_min_bytes, 1)
            or self._shm_failed
        ):
            return payload
        try:
            if self._shm is None:
                self._shm = zenoh.shm.ShmProvider.default_backend(cfg.shm_pool_mb << 20)
                self._shm_policy = zenoh.shm.GarbageCollect()
            buf = self._shm.alloc(len(payload), self._shm_policy)
        except zenoh.ZError as exc:  # the pool is full (or shared memory unavailable)
            if self._shm is None:
                self._shm_failed = True
                log.warning(
                    "%s: no shared-memory pool (%s); zenoh copies payloads", self.service, exc
                )
            self.status.count("shm_fallback")
            return payload
        buf[0 : len(payload)] = payload
        return buf

    def _declare_subscriber(
        self, key_expr: str, on_payload: Callable[[str, bytes], None], latched: bool = False
    ) -> None:
        def callback(sample: zenoh.Sample) -> None:
            on_payload(str(sample.key_expr), sample.payload.to_bytes())

        sub: Any
        if latched:
            # asks every (also every later-detected) AdvancedPublisher for its last sample
            history = zenoh.ext.HistoryConfig(detect_late_publishers=True, max_samples=1)
            sub = zenoh.ext.declare_advanced_subscriber(
                self.session, key_expr, callback, history=history
            )
        else:
            sub = self.session.declare_subscriber(key_expr, callback)
        self._entities.append(sub)
        self._own(lambda: self._drop(sub))

    def _drop(self, entity: Any) -> None:
        """Undeclare one entity of this session (a scope's end)."""
        for i, e in enumerate(self._entities):
            if e is entity:
                del self._entities[i]
                entity.undeclare()
                return

    def _declare_token(self, key: str) -> None:
        self._entities.append(self.session.liveliness().declare_token(key))

    def _watch_liveliness(self, key_expr: str, on_change: Callable[[str, bool], None]) -> None:
        def callback(sample: zenoh.Sample) -> None:
            on_change(str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT)

        sub = self.session.liveliness().declare_subscriber(key_expr, callback, history=True)
        self._entities.append(sub)
        self._own(lambda: self._drop(sub))

    def _close_transport(self) -> None:
        for ent in reversed(self._entities):
            try:
                ent.undeclare()
            except Exception as exc:
                log.debug("undeclare failed: %s", exc)
        self._entities.clear()
        self._publishers.clear()
        self.session.close()  # type: ignore[no-untyped-call]


def router_config(config: RouterConfig) -> zenoh.Config:
    """The zenoh.Config of the embedded router.

    The zenoh.Config of the embedded router: listen endpoints, lease, and the security
    settings (usrpwd dictionary, TLS certificate and key, access control).
    """
    conf = zenoh_config(
        BusConfig(
            mode="router",
            connect=[],
            listen=config.listen,
            lease_ms=config.lease_ms,
            keep_alive=config.keep_alive,
        )
    )
    if config.users_file is not None:
        conf.insert_json5(
            "transport/auth/usrpwd/dictionary_file", json.dumps(str(config.users_file))
        )
    if config.tls_certificate is not None and config.tls_private_key is not None:
        conf.insert_json5(
            "transport/link/tls/listen_certificate", json.dumps(str(config.tls_certificate))
        )
        conf.insert_json5(
            "transport/link/tls/listen_private_key", json.dumps(str(config.tls_private_key))
        )
    if config.access_control is not None:
        conf.insert_json5("access_control", json.dumps(config.access_control))
    return conf


class Router:
    """The embedded zenoh router that every service connects to (no zenohd needed).

    Opening fails (``zenoh.ZError``) when an endpoint cannot be bound or a security file
    (users, certificate, key) cannot be read.
    """

    def __init__(self, config: RouterConfig) -> None:
        self.config = config
        self.session = zenoh.open(router_config(config))

    def close(self) -> None:
        """Stop the router."""
        self.session.close()  # type: ignore[no-untyped-call]
