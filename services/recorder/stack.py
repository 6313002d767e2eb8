"""The replay's own stack: fresh perception to controller under a supervisor.

The services after the simulator the recorded run ran (:func:`pipeline`: perception,
mapper, cbf, the planner if its controller followed the planner's path, controller).

Their settings are those the recording's run used (``semnav.run`` metadata,
``service_settings``), so a lockstep replay of the frames recomputes the run; the
mapper starts without a snapshot (its snapshot goes to a fresh directory), and extra
``--set SERVICE.KEY=VALUE`` items are applied on top (how a user tests a change).
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from services.foundation.registry import REPLAYED
from services.foundation.stack_process import StackProcess, StackProcessError, free_port
from services.recorder.errors import RecordingError
from services.runtime import toml_value

PIPELINE = REPLAYED
"""What a replay of frames feeds, in data-flow order (the planner only where the recorded
run had one: its controller followed a path)."""


def pipeline(recorded: Mapping[str, Mapping[str, Any]]) -> tuple[str, ...]:
    """The services of :data:`PIPELINE` the recorded run ran.

    The planner iff its controller followed the planner's path (``follow_path``, on by default).
    """
    planner = "planner" in recorded and bool(
        recorded.get("controller", {}).get("follow_path", True)
    )
    return tuple(s for s in PIPELINE if s != "planner" or planner)


def replay_settings(
    recorded: Mapping[str, Mapping[str, Any]],
    lockstep: bool,
    snapshot_dir: Path,
    extra: Mapping[str, Mapping[str, Any]] | None = None,
) -> dict[str, dict[str, Any]]:
    """Per-service settings of the replay stack.

    The recorded ones of the pipeline, the mapper's snapshot in ``snapshot_dir``, the
    controller's clock, then ``extra``.
    """
    sets: dict[str, dict[str, Any]] = {s: dict(recorded.get(s, {})) for s in pipeline(recorded)}
    sets["mapper"]["snapshot_path"] = str((snapshot_dir / "mapper.snapshot").resolve())
    if lockstep:
        sets["controller"]["clock"] = "lockstep"
    for svc, values in (extra or {}).items():
        if svc not in sets:
            raise RecordingError(f"--set {svc}...: the replay stack runs only {', '.join(sets)}")
        sets[svc].update(values)
    return sets


def stack_toml(
    sets: Mapping[str, Mapping[str, Any]], namespace: str, router_port: int, api_port: int
) -> str:
    """The replay stack file (loopback router and API on the given ports)."""
    lines = [
        'name = "replay"',
        f"namespace = {toml_value(namespace)}",
        "[router]",
        f'listen = ["tcp/127.0.0.1:{router_port}"]',
        "[api]",
        'host = "127.0.0.1"',
        f"port = {api_port}",
        "[defaults]",
        'restart = "never"',
        "ready_timeout = 60.0",
    ]
    prev: str | None = None
    for name in [s for s in PIPELINE if s in sets]:
        lines += ["[[services]]", f'name = "{name}"']
        if prev is not None:
            lines.append(f'depends_on = ["{prev}"]')
        prev = name
        values = sets.get(name, {})
        if values:
            body = ", ".join(f"{json.dumps(k)} = {toml_value(v)}" for k, v in values.items())
            lines.append(f"set = {{ {body} }}")
    return "\n".join(lines) + "\n"


class ReplayStack:
    """A supervisor running :func:`stack_toml` in its own process group."""

    def __init__(
        self,
        workdir: Path,
        sets: Mapping[str, Mapping[str, Any]],
        namespace: str = "semnav",
        ready_timeout: float = 120.0,
    ) -> None:
        self.workdir = Path(workdir)
        self.workdir.mkdir(parents=True, exist_ok=True)
        router_port, api_port = free_port(), free_port()
        self.endpoint = f"tcp/127.0.0.1:{router_port}"
        self.stack_file = self.workdir / "replay_stack.toml"
        self.stack_file.write_text(stack_toml(sets, namespace, router_port, api_port))
        self.ready_timeout = ready_timeout
        self.process = StackProcess(
            self.stack_file,
            self.workdir / "replay_stack.log",
            api_port,
            name="the replay stack",
            args=("--log-level", "WARNING"),
        )
        self.api = self.process.api

    def start(self) -> ReplayStack:
        """Start the supervisor and wait until its stack is ready.

        Raises:
            RecordingError: it exited first or was not ready within ``ready_timeout`` s.
        """
        self.process.start()
        try:
            self.process.wait_ready(self.ready_timeout)
        except StackProcessError as exc:
            self.stop()
            raise RecordingError(str(exc)) from None
        return self

    def stop(self) -> None:
        """Stop the supervisor and its services (nothing if it is not running)."""
        self.process.stop()

    def __enter__(self) -> ReplayStack:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()
