"""The supervisor process: router, children, restart policy, liveliness, HTTP API.

Shape of uvicorn's multiprocess supervisor: signal handlers only enqueue; one loop
handles signals, API requests' effects, child exits, restarts and timed resumes.
Children run ``python -m <module> --connect <router> --namespace <ns> ...`` in their own
process group; they also stop by themselves if the supervisor disappears (see
``services.runtime``).
"""

from __future__ import annotations

import logging
import os
import queue
import re
import signal
import subprocess
import sys
import threading
import time
import uuid
from typing import Any

from schemas.keys import MAX_DELAY_MS, MAX_DELAY_SECONDS, RESET, delay_topic, status_topic
from schemas.messages import Goal, Reset, SettingsUpdate
from services.bus import Bus, Latest, LivelinessView, Publisher, open_bus
from services.foundation.stack import ServiceSpec, Stack, backoff_delay, should_restart
from services.runtime import RESET_ENV, handed_over
from services.supervisor.child import Child, service_arguments
from services.supervisor.forked import ForkServer
from services.supervisor.goal import StartGoal

log = logging.getLogger("semnav.supervisor")


class StartError(RuntimeError):
    """The stack cannot start: one line naming what (API port, router endpoint) and why."""


def _zenoh_reason(exc: Exception) -> str:
    """A zenoh error's message on one line, without the Rust source locations."""
    text = " ".join(str(exc).split())
    return re.sub(r" at \S+\.rs:\d+\.?", "", text)


class Supervisor:
    """Runs one stack. ``run()`` blocks until ``request_stop()`` (or a signal)."""

    def __init__(
        self, stack: Stack, python: str = sys.executable, goal: Goal | None = None
    ) -> None:
        self.stack = stack
        self.python = python
        self.goal = goal
        """Published once on the latched ``goal`` key when the bus opens (``semnav up``
        sends the scenario's goal) and served to any service that starts later, until a
        newer goal (a click) supersedes it (``services.supervisor.goal``)."""
        self.start_goal: StartGoal | None = None
        self.children = {s.name: Child(s) for s in stack.services}
        self._events: queue.Queue[tuple[str, Any]] = queue.Queue()
        self._lock = threading.RLock()
        self._stopping = threading.Event()
        self.ready = threading.Event()
        self.started_at = time.monotonic()
        self.stack_id = uuid.uuid4().hex
        """One per supervisor start, the same for every restart of a child: children see
        it as SEMNAV_STACK_ID (the mapper restores only the snapshot of its own stack)."""
        self.startup_seconds: float | None = None
        self.router: Any = None
        self.bus: Bus | None = None
        self.alive: LivelinessView | None = None
        self._delay_pubs: dict[str, Publisher[SettingsUpdate]] = {}
        self._resets: Latest[Reset] | None = None
        """The newest Reset/1 on the stack's bus (what a restarted service starts as of)."""
        self.forks: ForkServer | None = None
        """The fork server services start from (``services.supervisor.forked``); None:
        every service is spawned with ``python -m`` (``preload = false``, or another
        interpreter than the supervisor's)."""

    # -- commands (thread-safe; used by the API and signal handlers) ----------------------
    def request_stop(self) -> None:
        """Ask the main loop to stop every service and return."""
        self._events.put(("stop", None))

    def _child(self, name: str) -> Child:
        try:
            return self.children[name]
        except KeyError:
            raise KeyError(f"no service {name!r} in stack {self.stack.name!r}") from None

    def _running(self, name: str) -> tuple[Child, int]:
        """The child ``name`` and its process id; RuntimeError unless its process runs."""
        c = self._child(name)
        if c.proc is None or c.proc.poll() is not None:
            raise RuntimeError(f"{name} is not running")
        return c, c.proc.pid

    def kill(self, name: str) -> None:
        """SIGKILL a service and wait for it to go; the restart policy then applies."""
        with self._lock:
            c, pid = self._running(name)
            c.history.append(f"{time.time():.3f} kill")
            os.kill(pid, signal.SIGKILL)
            assert c.proc is not None  # running
            try:
                rc = c.proc.wait(timeout=c.spec.stop_timeout)
            except subprocess.TimeoutExpired:
                log.warning("%s still runs %.1f s after SIGKILL", name, c.spec.stop_timeout)
                return
            self._on_exit(c, rc, time.monotonic())

    def freeze(self, name: str, seconds: float | None = None) -> None:
        """SIGSTOP a service, optionally resuming it after ``seconds``."""
        with self._lock:
            c, pid = self._running(name)
            os.kill(pid, signal.SIGSTOP)
            c.state = "frozen"
            c.resume_at = time.monotonic() + seconds if seconds else None
            c.history.append(f"{time.time():.3f} freeze {seconds}")

    def resume(self, name: str) -> None:
        """Resume a frozen service (SIGCONT)."""
        with self._lock:
            c, pid = self._running(name)
            os.kill(pid, signal.SIGCONT)
            c.resume_at = None
            c.state = "running" if self._is_alive(name) else "starting"
            c.history.append(f"{time.time():.3f} resume")

    def delay(self, name: str, ms: int, seconds: float | None = None) -> None:
        """Make a service delay every message it publishes by ``ms``.

        Make a service delay every message it publishes by ``ms`` (0 = off), for
        ``seconds`` of wall time if given: a SettingsUpdate/1 on ``diag/delay/<name>``
        that the service's bus obeys (``services.bus.core``). A restarted service starts
        without delay.
        """
        if not 0 <= ms <= MAX_DELAY_MS:
            raise ValueError(f"ms: {ms} is not in [0, {MAX_DELAY_MS}]")
        if seconds is not None and not 0.0 < seconds <= MAX_DELAY_SECONDS:
            raise ValueError(f"seconds: {seconds} is not in (0, {MAX_DELAY_SECONDS}]")
        with self._lock:
            c, _ = self._running(name)
            pub = self._delay_pubs.get(name)
            if pub is None:
                if self.bus is None:
                    raise RuntimeError("the supervisor's bus is not open")
                pub = self.bus.publisher(delay_topic(name))
                self._delay_pubs[name] = pub
            values: dict[str, int | float] = {"delay_ms": ms}
            if seconds is not None:
                values["seconds"] = seconds
            pub.put(SettingsUpdate(service=name, values=dict(values), stamp=0.0))
            c.history.append(f"{time.time():.3f} delay {ms} ms for {seconds}")

    def restart(self, name: str) -> None:
        """Stop a service gracefully and start it again now."""
        with self._lock:
            c = self._child(name)
            self._terminate(c)
            c.restarts += 1
            self._spawn(c)

    def describe(self) -> list[dict[str, Any]]:
        """What the API lists: one row per service."""
        with self._lock:
            return [c.row(self._is_alive(c.spec.name)) for c in self.children.values()]

    # -- process handling -----------------------------------------------------------------
    def command(self, spec: ServiceSpec) -> list[str]:
        """The command line that starts service ``spec`` (module, namespace, router, settings)."""
        return [self.python, "-m", spec.python_module, *service_arguments(self.stack, spec)]

    def environment(self, name: str) -> dict[str, str]:
        """The environment service ``name`` starts with: the stack's id, the newest reset.

        After a Reset/1 a service started again starts as of it (``services.runtime.reset``).
        """
        env = {**os.environ, "PYTHONUNBUFFERED": "1", "SEMNAV_STACK_ID": self.stack_id}
        reset = self._resets.peek() if self._resets is not None else None
        if reset is not None:
            env[RESET_ENV] = handed_over(reset, name)
        return env

    def _spawn(self, c: Child) -> None:
        env = self.environment(c.spec.name)
        c.spawned_wall = time.time()
        if self.forks is not None:
            args = service_arguments(self.stack, c.spec)
            c.proc = self.forks.spawn(c.spec.python_module, args, env)
        else:
            c.proc = subprocess.Popen(self.command(c.spec), env=env, start_new_session=True)
        c.state = "starting"
        c.started_at = time.monotonic()
        c.restart_at = None
        c.exit_code = None
        c.history.append(f"{time.time():.3f} start pid {c.proc.pid}")
        log.info("started %s (pid %d)", c.spec.name, c.proc.pid)

    def _terminate(self, c: Child) -> None:
        p = c.proc
        if p is None or p.poll() is not None:
            return
        try:
            os.kill(p.pid, signal.SIGCONT)  # a frozen child cannot handle SIGTERM
            p.terminate()
            p.wait(timeout=c.spec.stop_timeout)
        except subprocess.TimeoutExpired:
            log.warning("%s ignored SIGTERM for %.1f s: SIGKILL", c.spec.name, c.spec.stop_timeout)
            p.kill()
            p.wait()
        except ProcessLookupError:  # it exited on its own meanwhile
            p.wait()
        c.exit_code = p.returncode
        c.state = "stopped"

    def _is_alive(self, name: str) -> bool:
        return self.alive is not None and self.alive.is_alive(name)

    # -- main loop ------------------------------------------------------------------------
    def _poll_events(self, timeout: float) -> None:
        try:
            kind, _ = self._events.get(timeout=timeout)
        except queue.Empty:
            return
        if kind == "stop":
            self._stopping.set()

    def install_signal_handlers(self) -> None:
        """Stop the stack on SIGINT and SIGTERM (through the main loop's queue)."""

        def on_signal(signum: int, _frame: object) -> None:
            self._events.put(("stop", signum))

        signal.signal(signal.SIGINT, on_signal)
        signal.signal(signal.SIGTERM, on_signal)

    def open(self) -> None:
        """Start the fork server, open the router and the supervisor's own bus.

        StartError when the router cannot listen (an endpoint's port is taken, a
        security file cannot be read). ``start`` opens them unless this did.
        """
        import zenoh

        from services.bus.zenoh_bus import Router

        if self.bus is not None:
            return
        if self.stack.preload and self.python == sys.executable:
            self.forks = ForkServer(s.python_module for s in self.stack.services)
            self.forks.start()
        try:
            self.router = Router(self.stack.router)
        except zenoh.ZError as exc:
            raise StartError(f"cannot open the router: {_zenoh_reason(exc)}") from None
        self.bus = open_bus(
            "supervisor",
            self.stack.router.client_config(self.stack.namespace),
        )
        self.alive = self.bus.liveliness()
        self._resets = self.bus.latest(RESET)
        for c in self.children.values():
            c.status = self.bus.latest(status_topic(c.spec.name))
            self._delay_pubs[c.spec.name] = self.bus.publisher(delay_topic(c.spec.name))
        self.bus.start()

    def start(self) -> None:
        """Open the router and the supervisor's own bus (``open``), then start every service."""
        self.open()
        assert self.bus is not None  # opened
        if self.goal is not None:
            self.start_goal = StartGoal(self.bus, self.goal)
            sent = self.start_goal.sent
            log.info(
                "goal (%.2f, %.2f), tolerance %.2f m, sent (latched)",
                sent.x,
                sent.y,
                sent.tolerance,
            )
        if not self._start_all():
            return
        self.startup_seconds = time.monotonic() - self.started_at
        self.ready.set()
        log.info("stack %r up in %.2f s", self.stack.name, self.startup_seconds)

    def _start_all(self) -> bool:
        """Start every service once the services it depends on are ready.

        Start every service as soon as the services it ``depends_on`` are ready (hold
        their liveliness token), so independent services start together. A service that
        exits before its token, or does not become ready within its ``ready_timeout``, is
        logged as what happened and its dependents are started anyway, as in a one-by-one
        start; a stop asked for meanwhile (Ctrl-C) ends the start-up as interrupted.
        Returns False when it was interrupted.
        """
        pending = list(self.stack.start_order())
        settled: set[str] = set()  # ready, or given up on
        starting: dict[str, float] = {}  # name -> deadline
        while pending or starting:
            if self._stopping.is_set():
                waiting = ", ".join(sorted(starting)) or "the next service"
                log.warning(
                    "start-up interrupted (stop requested) while waiting for %s to "
                    "become ready; stopping the stack",
                    waiting,
                )
                return False
            for spec in list(pending):
                if all(d in settled for d in spec.depends_on):
                    pending.remove(spec)
                    with self._lock:
                        self._spawn(self.children[spec.name])
                    starting[spec.name] = time.monotonic() + spec.ready_timeout
            for name, deadline in list(starting.items()):
                c = self.children[name]
                waited = time.monotonic() - c.started_at
                if self._is_alive(name):
                    c.state = "running"
                elif c.proc is not None and c.proc.poll() is not None:
                    log.error(
                        "%s exited (%s) %.2f s after its start, before it became ready",
                        name,
                        c.proc.returncode,
                        waited,
                    )
                elif time.monotonic() >= deadline:
                    log.error("%s did not become ready within %.0f s", name, c.spec.ready_timeout)
                else:
                    continue
                del starting[name]
                settled.add(name)
            if starting:
                self._poll_events(0.01)
        return True

    def tick(self) -> None:
        """One pass of supervision: reap, restart, resume, refresh states, the goal."""
        now = time.monotonic()
        if self.start_goal is not None:
            self.start_goal.check()
        with self._lock:
            for c in self.children.values():
                if c.proc is not None and c.state not in ("stopped", "exited", "failed", "backoff"):
                    rc = c.proc.poll()
                    if rc is not None:
                        self._on_exit(c, rc, now)
                if c.state == "backoff" and c.restart_at is not None and now >= c.restart_at:
                    c.restarts += 1
                    self._spawn(c)
                if c.state == "frozen" and c.resume_at is not None and now >= c.resume_at:
                    self.resume(c.spec.name)
                if c.state == "starting" and self._is_alive(c.spec.name):
                    c.state = "running"
                if c.state == "running" and now - c.started_at > c.spec.stable_after:
                    c.failures = 0

    def _on_exit(self, c: Child, rc: int, now: float) -> None:
        c.exit_code = rc
        c.history.append(f"{time.time():.3f} exit {rc}")
        if should_restart(c.spec.restart, rc, self._stopping.is_set()):
            c.failures += 1
            delay = backoff_delay(c.spec, c.failures)
            c.state = "backoff"
            c.restart_at = now + delay
            log.warning("%s exited (%d); restarting in %.2f s", c.spec.name, rc, delay)
        else:
            c.state = "exited" if rc == 0 else "failed"
            log.warning(
                "%s exited (%d); policy %s: not restarting", c.spec.name, rc, c.spec.restart
            )

    def run(self) -> None:
        """Start the stack and supervise it until asked to stop; then stop everything."""
        try:
            self.start()
            while not self._stopping.is_set():
                self._poll_events(0.05)
                self.tick()
        finally:
            self.shutdown()

    def shutdown(self) -> None:
        """Stop services in reverse dependency order, then the bus and the router."""
        self._stopping.set()
        with self._lock:
            for spec in reversed(self.stack.start_order()):
                c = self.children[spec.name]
                self._terminate(c)
                if c.proc is not None:  # not for a start that ended before it
                    log.info("stopped %s", spec.name)
        if self.bus is not None:
            self.bus.close()
            self.bus = None
            self._delay_pubs.clear()
        if self.router is not None:
            self.router.close()
            self.router = None
