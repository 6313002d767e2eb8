"""Start services by forking a process that has already imported them.

Seven Python services starting at once on a small machine spend most of their start-up
importing the same libraries (numpy, scipy, pydantic, the schemas, zenoh, ...), each on
its own. The supervisor instead asks the standard library's fork server
(:mod:`multiprocessing`, ``forkserver`` start method) to import, once, every module the
stack's ``python -m`` entry points import at their top level; each service is then a
fork of that process that runs its module as ``__main__``, as ``python -m`` would.

A forked service is the same program as a spawned one: its own session and process
group, the supervisor's environment plus the service's, ``sys.argv`` as ``python -m``
sets it (``ps`` shows that command line, through ``setproctitle``), atexit handlers run
at exit, exit code (negative: the signal) reported to the supervisor. Only the import is
shared. The fork server is a child of the supervisor and exits with it (its services
then see their parent go and stop, as they do when a spawning supervisor dies).
``preload = false`` in a stack file starts every service with ``python -m`` in a fresh
interpreter instead.
"""

from __future__ import annotations

import ast
import atexit
import importlib.util
import logging
import multiprocessing
import multiprocessing.context
import multiprocessing.forkserver
import os
import runpy
import subprocess
import sys
from collections.abc import Iterable, Mapping, Sequence
from typing import Protocol

import setproctitle

log = logging.getLogger("semnav.supervisor")


class ServiceProcess(Protocol):
    """What the supervisor needs of a running service (``subprocess.Popen``'s names)."""

    @property
    def pid(self) -> int:
        """The service's process id."""
        ...

    @property
    def returncode(self) -> int | None:
        """Exit code once it exited (negative: killed by that signal), else None."""
        ...

    def poll(self) -> int | None:
        """The exit code if it exited, else None (does not block)."""
        ...

    def wait(self, timeout: float | None = None) -> int:
        """Block until it exits; ``subprocess.TimeoutExpired`` after ``timeout`` s."""
        ...

    def terminate(self) -> None:
        """SIGTERM."""
        ...

    def kill(self) -> None:
        """SIGKILL."""
        ...


def entry_imports(modules: Iterable[str]) -> list[str]:
    """The modules that the ``python -m`` entry points of ``modules`` import at top level.

    For a package ``services.cbf`` that is what ``services/cbf/__main__.py`` imports
    (``services.cbf.config``, ``services.cbf.node``, ``services.runtime``, ...), not the
    ``__main__`` module itself, which the service runs. A module that cannot be found
    contributes nothing (its service then fails at its own start, with its own error).
    """
    out: list[str] = []
    for module in modules:
        try:
            spec = importlib.util.find_spec(module)
            if spec is not None and spec.submodule_search_locations is not None:
                spec = importlib.util.find_spec(f"{module}.__main__")
        except (ImportError, ValueError):
            continue
        if spec is None or spec.origin is None or not spec.origin.endswith(".py"):
            continue
        try:
            with open(spec.origin, encoding="utf-8") as f:
                tree = ast.parse(f.read(), spec.origin)
        except (OSError, SyntaxError):
            continue
        for node in tree.body:
            if isinstance(node, ast.Import):
                out += [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                out.append(node.module)
    return list(dict.fromkeys(m for m in out if m != "__future__"))


def _run_module(module: str, args: Sequence[str], env: Mapping[str, str]) -> None:
    """The forked child: become ``python -m module args`` with environment ``env``."""
    # What ps and /proc/PID/cmdline show: the command line it would have been started
    # with (before the environment changes: setproctitle finds its room from it).
    setproctitle.setproctitle(" ".join([sys.executable, "-m", module, *args]))
    os.setsid()
    # A fork server lives while anyone holds its "alive" pipe, and multiprocessing hands
    # that pipe to every child: the server would outlive a killed supervisor, and with
    # it the services, whose parent it is. Dropped here, the server goes with the
    # supervisor and the services see their parent go.
    server = multiprocessing.forkserver._forkserver
    alive = getattr(server, "_forkserver_alive_fd", None)
    if alive is not None:
        os.close(alive)
        server._forkserver_alive_fd = None  # type: ignore[attr-defined]
    os.environ.clear()
    os.environ.update(env)
    if env.get("PYTHONUNBUFFERED"):
        for stream in (sys.stdout, sys.stderr):
            reconfigure = getattr(stream, "reconfigure", None)
            if reconfigure is not None:
                reconfigure(line_buffering=True, write_through=True)
    sys.argv = [module, *args]
    try:
        runpy.run_module(module, run_name="__main__", alter_sys=True)
    finally:
        # multiprocessing ends a child with os._exit: run what `python -m` would at exit.
        atexit._run_exitfuncs()


class ForkedService:
    """A service forked from the fork server (a ``subprocess.Popen`` look-alike)."""

    def __init__(
        self,
        context: multiprocessing.context.ForkServerContext,
        module: str,
        args: Sequence[str],
        env: Mapping[str, str],
    ) -> None:
        self.args = [module, *args]
        self._proc = context.Process(
            target=_run_module, args=(module, list(args), dict(env)), name=module
        )
        self._proc.start()
        pid = self._proc.pid
        assert pid is not None  # started
        self._pid = pid

    @property
    def pid(self) -> int:
        """The service's process id."""
        return self._pid

    @property
    def returncode(self) -> int | None:
        """Exit code once it exited (negative: killed by that signal), else None."""
        return self._proc.exitcode

    def poll(self) -> int | None:
        """The exit code if it exited, else None (does not block)."""
        return self._proc.exitcode

    def wait(self, timeout: float | None = None) -> int:
        """Block until it exits; ``subprocess.TimeoutExpired`` after ``timeout`` s."""
        self._proc.join(timeout)
        rc = self._proc.exitcode
        if rc is None:
            raise subprocess.TimeoutExpired(self.args, timeout or 0.0)
        return rc

    def terminate(self) -> None:
        """SIGTERM."""
        if self._proc.exitcode is None:
            self._proc.terminate()

    def kill(self) -> None:
        """SIGKILL."""
        if self._proc.exitcode is None:
            self._proc.kill()


class ForkServer:
    """The stack's fork server: started early, preloaded with the services' imports."""

    def __init__(self, modules: Iterable[str]) -> None:
        self.preload = entry_imports(modules)
        self.context = multiprocessing.get_context("forkserver")
        # The standard library keeps one fork server per process: a second supervisor in
        # the same process (tests) shares the first one's, with its preload.
        self.context.set_forkserver_preload(self.preload)

    def start(self) -> None:
        """Start the fork server now (once per process); it imports the preload meanwhile."""
        multiprocessing.forkserver.ensure_running()
        log.debug("fork server up, preloading %d modules", len(self.preload))

    def spawn(self, module: str, args: Sequence[str], env: Mapping[str, str]) -> ForkedService:
        """Fork ``python -m module args`` with environment ``env``."""
        return ForkedService(self.context, module, args, env)
