"""Compose (stack) files: which services run, with what settings, in what order.

A stack file is TOML::

    name = "default"
    [router]
    listen = ["tcp/127.0.0.1:7447"]     # the embedded zenoh router
    # users_file = "users.txt"          # optional: docs/security.md (auth, TLS, ACL)
    # user = "semnav"
    # password_file = "semnav.password"
    [api]
    host = "127.0.0.1"
    port = 7450
    [defaults]                           # any ServiceSpec field, for every service
    restart = "on-failure"
    [[services]]
    name = "simulator"
    set = { clock = "lockstep", scenario = "corridor" }
    restart = "always"
    depends_on = []

``load_stack`` rejects a bad file with a :class:`StackError` that names the file and
the line (syntax errors) or the field (``services[1].restart: ...``).
"""

from __future__ import annotations

import importlib.machinery
import importlib.util
import re
import tomllib
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from services.bus.config import RouterConfig
from services.foundation.registry import SERVICES

RestartPolicy = Literal["never", "on-failure", "always"]
_NAME = re.compile(r"^[a-z][a-z0-9_-]{0,31}$")
COMPOSE_DIR = Path(__file__).resolve().parents[2] / "compose"


class StackError(ValueError):
    """A stack file that cannot be used; the message names the file and field or line."""


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid")


class ServiceSpec(_Strict):
    """One service of the stack."""

    name: str = Field(description="service name, also its bus identity")
    module: str | None = Field(None, description="python module to run (services.<name>)")
    args: list[str] = Field(default_factory=list, description="extra command-line arguments")
    set: dict[str, Any] = Field(default_factory=dict, description="--set overrides")
    config: str | None = Field(None, description="--config TOML file, relative to the stack")
    depends_on: list[str] = Field(default_factory=list)
    restart: RestartPolicy = "on-failure"
    backoff_initial: float = Field(0.5, gt=0, le=60, description="first restart delay, s")
    backoff_max: float = Field(10.0, gt=0, le=600, description="restart delay cap, s")
    stable_after: float = Field(10.0, gt=0, description="uptime that resets the backoff, s")
    ready_timeout: float = Field(30.0, gt=0, description="wait for its liveliness token, s")
    stop_timeout: float = Field(5.0, gt=0, description="SIGTERM to SIGKILL, s")

    @model_validator(mode="after")
    def _check(self) -> ServiceSpec:
        if not _NAME.match(self.name):
            raise ValueError(f"name {self.name!r} must match {_NAME.pattern}")
        return self

    @property
    def python_module(self) -> str:
        """The module the supervisor starts with ``python -m``."""
        return self.module or f"services.{self.name}"


class RouterSpec(RouterConfig):
    """``[router]`` of a stack file: the bus's RouterConfig."""


API_PORT = 7450
"""The port of the supervisor's HTTP API unless a stack file's ``[api]`` says otherwise."""
DEFAULT_API = f"http://127.0.0.1:{API_PORT}"
"""Where ``semnav status``, the actions and ``semnav record --api`` find a supervisor."""


class ApiSpec(_Strict):
    """``[api]``: where the supervisor's HTTP API listens."""

    host: str = "127.0.0.1"
    port: int = Field(API_PORT, ge=0, le=65535)


class Stack(_Strict):
    """A whole stack file."""

    name: str = "stack"
    namespace: str = "semnav"
    router: RouterSpec = Field(default_factory=RouterSpec)
    api: ApiSpec = Field(default_factory=ApiSpec)
    services: list[ServiceSpec] = Field(default_factory=list)
    preload: bool = Field(
        True,
        description="start services as forks of one process that has imported their "
        "entry points' modules (shared imports: a faster start); false: each in a fresh "
        "interpreter",
    )
    base_dir: Path = Field(Path("."), exclude=True)

    @model_validator(mode="after")
    def _check(self) -> Stack:
        names = [s.name for s in self.services]
        seen: set[str] = set()
        for i, s in enumerate(self.services):
            if s.name in seen:
                raise ValueError(f"services[{i}].name: duplicate service {s.name!r}")
            seen.add(s.name)
            for d in s.depends_on:
                if d not in names:
                    raise ValueError(f"services[{i}].depends_on: unknown service {d!r}")
        self.start_order()  # raises on a cycle
        return self

    def start_order(self) -> list[ServiceSpec]:
        """Services in dependency order (stable: file order among independents)."""
        by_name = {s.name: s for s in self.services}
        order: list[ServiceSpec] = []
        state: dict[str, int] = {}

        def visit(name: str, path: list[str]) -> None:
            if state.get(name) == 2:
                return
            if state.get(name) == 1:
                raise ValueError(f"depends_on: cycle {' -> '.join([*path, name])}")
            state[name] = 1
            for d in by_name[name].depends_on:
                visit(d, [*path, name])
            state[name] = 2
            order.append(by_name[name])

        for s in self.services:
            visit(s.name, [])
        return order

    def has(self, name: str) -> bool:
        """Whether the stack runs a service named ``name``."""
        return any(s.name == name for s in self.services)

    def service(self, name: str) -> ServiceSpec:
        """The service named ``name``; KeyError if the stack has none."""
        for s in self.services:
            if s.name == name:
                return s
        raise KeyError(name)


def _format_errors(exc: ValidationError, prefix: str | None = None) -> str:
    out = []
    for err in exc.errors(include_url=False):
        parts: list[str] = [] if prefix is None else [prefix]
        for p in err["loc"]:
            if isinstance(p, int):
                parts[-1] = f"{parts[-1]}[{p}]" if parts else f"[{p}]"
            else:
                parts.append(str(p))
        msg = str(err["msg"]).removeprefix("Value error, ")
        out.append(f"{'.'.join(parts)}: {msg}" if parts else msg)
    return "; ".join(out)


def resolve_stack_path(name_or_path: str) -> Path:
    """A shipped stack name (``default``) or any path to a TOML file."""
    p = Path(name_or_path)
    if p.suffix == ".toml" or p.exists():
        return p
    shipped = COMPOSE_DIR / f"{name_or_path}.toml"
    if shipped.exists():
        return shipped
    known = sorted(q.stem for q in COMPOSE_DIR.glob("*.toml"))
    raise StackError(f"no stack file {name_or_path!r} (shipped: {', '.join(known)})")


def parse_stack(text: str, source: str = "<string>", base_dir: Path | None = None) -> Stack:
    """A stack file's text, validated; StackError names ``source`` and the line or field."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise StackError(f"{source}: {exc}") from None
    defaults = data.pop("defaults", {})
    if not isinstance(defaults, dict):
        raise StackError(f"{source}: defaults: must be a table")
    try:
        # On its own, so that a bad default is named once, not in every service.
        ServiceSpec.model_validate({"name": "defaults", **defaults})
    except ValidationError as exc:
        raise StackError(f"{source}: {_format_errors(exc, 'defaults')}") from None
    services = data.get("services", [])
    if isinstance(services, list):
        data["services"] = [{**defaults, **s} if isinstance(s, dict) else s for s in services]
    try:
        stack = Stack.model_validate(data)
    except ValidationError as exc:
        raise StackError(f"{source}: {_format_errors(exc)}") from None
    stack.base_dir = base_dir or Path(".")
    stack.router = stack.router.with_base(stack.base_dir)
    return stack


def runnable(module: str) -> bool:
    """Whether ``python -m module`` finds something to run.

    That is a module, or a package with a ``__main__``; only the module's parent
    packages are imported to find out.
    """
    try:
        spec = importlib.util.find_spec(module)
    except (ImportError, ValueError):  # a parent package that is missing, or not one
        return False
    if spec is None:
        return False
    if spec.submodule_search_locations is None:
        return True
    main = importlib.machinery.PathFinder.find_spec(
        f"{module}.__main__", list(spec.submodule_search_locations)
    )
    return main is not None


def check_modules(stack: Stack, source: str) -> None:
    """StackError naming the first service whose module ``python -m`` cannot run."""
    for i, s in enumerate(stack.services):
        if runnable(s.python_module):
            continue
        if s.module is None:
            raise StackError(
                f"{source}: services[{i}].name: no service {s.name!r} (semnav's services: "
                f'{", ".join(SERVICES)}; another program needs its module = "...")'
            )
        raise StackError(f"{source}: services[{i}].module: no runnable module {s.module!r}")


def load_stack(name_or_path: str) -> Stack:
    """A shipped stack by name, or a stack file by path, validated.

    Beyond :func:`parse_stack`, every service's module must be one ``python -m`` can run.
    """
    path = resolve_stack_path(name_or_path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise StackError(f"{path}: {exc.strerror}") from None
    stack = parse_stack(text, str(path), path.parent)
    check_modules(stack, str(path))
    return stack


def backoff_delay(spec: ServiceSpec, consecutive_failures: int) -> float:
    """Restart delay after the n-th consecutive failure (n >= 1): doubling, capped."""
    n = max(1, consecutive_failures)
    return float(min(spec.backoff_max, spec.backoff_initial * 2 ** (n - 1)))


def should_restart(policy: RestartPolicy, returncode: int, stopping: bool) -> bool:
    """Restart policy as data: never, on-failure (non-zero exit or signal), always."""
    if stopping or policy == "never":
        return False
    return policy == "always" or returncode != 0
