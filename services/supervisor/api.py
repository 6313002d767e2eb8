"""The supervisor's HTTP API (FastAPI on uvicorn, bound to 127.0.0.1 by default).

    GET  /health                         -> {"ok": true, "ready": bool}
    GET  /services                       -> [ {name, pid, state, alive, restarts, ...} ]
    GET  /services/{name}
    POST /services/{name}/kill           SIGKILL (the restart policy applies)
    POST /services/{name}/freeze?seconds=N   SIGSTOP, SIGCONT after N s if given
    POST /services/{name}/resume         SIGCONT
    POST /services/{name}/restart        graceful stop, then start
    POST /services/{name}/delay?ms=N[&seconds=S]
                                         the service delays every message it publishes
                                         by N ms (0 = off), off again after S s if given

The delay is fault injection through the bus: the supervisor publishes SettingsUpdate/1
``{"delay_ms": N[, "seconds": S]}`` on ``<ns>/diag/delay/<name>``; the service's bus (not
the service) obeys it by sleeping N ms before each put, which holds up the service's loop
like a slow service (gauge ``delay_ms`` in its status; see ``services.bus.core``).
"""

from __future__ import annotations

import errno
import logging
import os
import socket
import threading
from typing import Any

import uvicorn
from fastapi import FastAPI, HTTPException, Query

from schemas.keys import MAX_DELAY_MS, MAX_DELAY_SECONDS
from services.supervisor.node import StartError, Supervisor

log = logging.getLogger("semnav.supervisor")


def make_app(sup: Supervisor) -> FastAPI:
    """The FastAPI app of the supervisor's HTTP API over ``sup``."""
    app = FastAPI(title="semnav supervisor", version="1")

    def act(name: str, fn: Any, *args: Any) -> dict[str, Any]:
        try:
            fn(name, *args)
        except KeyError as exc:
            raise HTTPException(404, str(exc.args[0])) from None
        except RuntimeError as exc:
            raise HTTPException(409, str(exc)) from None
        except ValueError as exc:
            raise HTTPException(422, str(exc)) from None
        return next(r for r in sup.describe() if r["name"] == name)

    @app.get("/health")
    def health() -> dict[str, Any]:
        return {
            "ok": True,
            "ready": sup.ready.is_set(),
            "stack": sup.stack.name,
            "startup_seconds": sup.startup_seconds,
            "router": sup.stack.router.client_endpoints(),
            "namespace": sup.stack.namespace,
        }

    @app.get("/services")
    def services() -> list[dict[str, Any]]:
        return sup.describe()

    @app.get("/services/{name}")
    def service(name: str) -> dict[str, Any]:
        for r in sup.describe():
            if r["name"] == name:
                return r
        raise HTTPException(404, f"no service {name!r}")

    @app.post("/services/{name}/kill")
    def kill(name: str) -> dict[str, Any]:
        return act(name, sup.kill)

    @app.post("/services/{name}/freeze")
    def freeze(name: str, seconds: float | None = Query(None, gt=0, le=3600)) -> dict[str, Any]:
        return act(name, sup.freeze, seconds)

    @app.post("/services/{name}/resume")
    def resume(name: str) -> dict[str, Any]:
        return act(name, sup.resume)

    @app.post("/services/{name}/delay")
    def delay(
        name: str,
        ms: int = Query(ge=0, le=MAX_DELAY_MS),
        seconds: float | None = Query(None, gt=0, le=MAX_DELAY_SECONDS),
    ) -> dict[str, Any]:
        return act(name, sup.delay, ms, seconds)

    @app.post("/services/{name}/restart")
    def restart(name: str) -> dict[str, Any]:
        return act(name, sup.restart)

    return app


class ApiServer:
    """uvicorn in a background thread (it skips signal handlers off the main thread).

    The port is bound when this is made, so that a port in use is a StartError before
    any service starts rather than a log line of uvicorn's thread. Should the server
    stop by itself later, it asks the supervisor to stop the stack (``failed``).
    """

    def __init__(self, sup: Supervisor, host: str, port: int) -> None:
        self.sup = sup
        self.socket = _listen(host, port)
        self.host = host
        self.port: int = self.socket.getsockname()[1]
        """The port it listens on (the OS's pick when asked for port 0)."""
        self.failed = False
        """Whether the server stopped without being asked to (the stack then stops)."""
        self._stopping = False
        config = uvicorn.Config(
            make_app(sup),
            host=host,
            port=self.port,
            log_level="warning",
            access_log=False,
            lifespan="off",
        )
        self.server = uvicorn.Server(config)
        self.thread = threading.Thread(target=self._serve, name="api", daemon=True)

    def _serve(self) -> None:
        try:
            self.server.run(sockets=[self.socket])
        except Exception:
            log.exception("the API server failed")
        finally:
            # uvicorn ends a failed start with SystemExit, which only ends this thread.
            if not self._stopping:
                self.failed = True
                log.error("the API on %s:%d stopped; stopping the stack", self.host, self.port)
                self.sup.request_stop()

    def start(self) -> None:
        """Serve the API in a background thread."""
        self.thread.start()

    def stop(self) -> None:
        """Stop serving the API and wait for its thread; close its socket."""
        self._stopping = True
        self.server.should_exit = True
        if self.thread.is_alive():
            self.thread.join(timeout=5.0)
        self.socket.close()


def _listen(host: str, port: int) -> socket.socket:
    """A TCP socket listening on ``host:port``; StartError naming them if it cannot."""
    try:
        family = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM)[0][0]
        return socket.create_server((host, port), family=family, backlog=2048)
    except OSError as exc:
        # create_server's message repeats the address; getaddrinfo's errno is its own.
        reason = os.strerror(exc.errno) if exc.errno and exc.errno > 0 else exc.strerror
        hint = " (--api-port picks another port)" if exc.errno == errno.EADDRINUSE else ""
        raise StartError(f"cannot serve the API on {host}:{port}: {reason or exc}{hint}") from None
