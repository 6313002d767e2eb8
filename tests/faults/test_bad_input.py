"""Bad input: malformed payloads on every key while the whole stack drives (issue 9).

The closed loop runs in lockstep on ``corridor`` under the supervisor (the run's own
stack file, ``services.runner.stack.stack_toml``), driven by this test. On every
simulated frame the test publishes a batch of malformed payloads, spread over every key
of the contract (``schemas.keys.TOPICS``, ``settings/<service>``, ``status/<service>``
and the buses' ``diag/delay/<service>``): random bytes, truncated and bit-flipped
msgpack of valid messages, wrong schema names and versions, wrong types, NaN and inf,
wrong array dtypes and shapes, arrays declaring more than the size limit with a few
bytes of data, empty maps, non-maps and deeply nested junk. Every payload is checked
locally first: it must fail ``schemas.codec.decode`` with a WireError (anything else is
a codec bug and fails the test), so that no payload could act as a valid command.

Asserted: no service crashes or restarts; every rejection is counted, exactly, in the
``rejected.<key>`` counter of each service subscribed to the key and nowhere else (the
test's own observer session stands in for a recorder or dashboard and decodes every
key); and the robot's trajectory is, frame by frame, the one of a clean run with the
same seed (same frames at the same sim times, positions within 1 um).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import msgpack
import numpy as np
import pytest
import zenoh
from hypothesis import given, settings
from hypothesis import strategies as st

from schemas import MESSAGES, Message, WireError, decode, encode
from schemas.keys import (
    DELAY_SUFFIX,  # the output-delay requests every bus obeys
    RESET,
    SIM_EVENTS,
    SIM_TRUTH,
    TOPICS,
    Topic,
    schema_for,
)
from schemas.messages import (
    BY_SCHEMA,
    SettingsUpdate,
    SimControl,
)
from services.bus import BusConfig
from services.bus.zenoh_bus import zenoh_config
from services.foundation.registry import PIPELINE
from services.runner.config import RunSettings
from tests.conftest import Procs
from tests.schemas.samples import SAMPLES
from tests.stack_harness import StackUnderTest
from tests.util import wait_for

# -- who listens to what -----------------------------------------------------------------

SUBSCRIPTIONS: dict[str, set[str]] = {
    "simulator": {"controller/cmd_vel", "sim/control"},
    "perception": {"sim/frame", "settings/perception"},
    "mapper": {"perception/observations", "settings/mapper", "mapper/library_request"},
    "cbf": {"mapper/objects", "settings/cbf"},
    "planner": {"cbf/grid", "perception/pose", "goal", "controller/cmd_vel", "settings/planner"},
    "controller": {"perception/pose", "cbf/grid", "goal", "planner/path", "settings/controller"},
    # the newest reset: what a service it starts again starts as of
    "supervisor": {f"status/{s}" for s in PIPELINE} | {"reset"},
}
"""Keys each process of the stack decodes (besides its own diag/delay key)."""
if DELAY_SUFFIX:
    for _svc, _keys in SUBSCRIPTIONS.items():
        _keys.add(f"{DELAY_SUFFIX}/{_svc}")
for _svc in PIPELINE:  # every service started through the runtime obeys Reset/1
    SUBSCRIPTIONS[_svc].add(RESET.suffix)

KEYS: list[str] = [
    *TOPICS,
    *(f"settings/{s}" for s in PIPELINE),
    *(f"status/{s}" for s in (*PIPELINE, "supervisor")),
    *((f"{DELAY_SUFFIX}/{s}" for s in (*PIPELINE, "supervisor")) if DELAY_SUFFIX else ()),
]
"""Every key of the contract that a stack of the closed loop uses."""


def model_of(key: str) -> type[Message]:
    if DELAY_SUFFIX and key.startswith(DELAY_SUFFIX + "/"):
        return SettingsUpdate
    return schema_for(key)


# -- malformed payloads ------------------------------------------------------------------

Path_ = tuple[str | int, ...]
ARRAY_KEYS = {"dtype", "shape", "data"}


def is_array(v: Any) -> bool:
    return isinstance(v, dict) and set(v) == ARRAY_KEYS


def walk(obj: Any, path: Path_ = ()) -> Iterator[tuple[Path_, Any]]:
    """Every (path, value) below the top map: containers, leaves and array maps."""
    if path:
        yield path, obj
    if is_array(obj):
        return
    if isinstance(obj, dict):
        for k, v in obj.items():
            yield from walk(v, (*path, k))
    elif isinstance(obj, list):
        for i, v in enumerate(obj):
            yield from walk(v, (*path, i))


def set_at(obj: Any, path: Path_, value: Any) -> None:
    for p in path[:-1]:
        obj = obj[p]
    obj[path[-1]] = value


def del_at(obj: Any, path: Path_) -> None:
    for p in path[:-1]:
        obj = obj[p]
    del obj[path[-1]]


def pick(rng: np.random.Generator, items: list[Any]) -> Any:
    return items[int(rng.integers(len(items)))] if items else None


def deep(depth: int, rng: np.random.Generator) -> Any:
    junk: Any = pick(rng, [0, "x", None, b"\x00", 1.5])
    for _ in range(depth):
        junk = [junk] if rng.random() < 0.5 else {"k": junk}
    return junk


JUNK_VALUES: list[Any] = [
    "x",
    "",
    1.5,
    -3,
    0,
    True,
    None,
    [1, 2],
    [],
    {"a": 1},
    {},
    b"\x00\x01",
    2**63,
    -(2**63),
]


def _wrong_type(obj: dict[str, Any], rng: np.random.Generator) -> Any:
    path, v = pick(rng, [(p, v) for p, v in walk(obj) if p != ("schema",)])
    new = pick(rng, [j for j in JUNK_VALUES if type(j) is not type(v)])
    set_at(obj, path, new)
    return obj


def _nan_inf(obj: dict[str, Any], rng: np.random.Generator) -> Any:
    floats = [p for p, v in walk(obj) if isinstance(v, float)]
    set_at(obj, pick(rng, floats), pick(rng, [math.nan, math.inf, -math.inf]))
    return obj


def _arrays(obj: dict[str, Any]) -> list[Path_]:
    return [p for p, v in walk(obj) if is_array(v)]


def _array_nonfinite(obj: dict[str, Any], rng: np.random.Generator) -> Any:
    paths = [
        p
        for p in _arrays(obj)
        if np.dtype(obj_at(obj, p)["dtype"]).kind == "f" and math.prod(obj_at(obj, p)["shape"]) > 0
    ]
    if not paths:
        return None
    a = obj_at(obj, pick(rng, paths))
    arr = np.frombuffer(a["data"], dtype=np.dtype(a["dtype"])).copy()
    arr[int(rng.integers(arr.size))] = pick(rng, [np.nan, np.inf, -np.inf])
    a["data"] = arr.tobytes()
    return obj


def obj_at(obj: Any, path: Path_) -> Any:
    for p in path:
        obj = obj[p]
    return obj


def _array_dtype(obj: dict[str, Any], rng: np.random.Generator) -> Any:
    a = obj_at(obj, pick(rng, _arrays(obj)) or ())
    if not is_array(a):
        return None
    a["dtype"] = pick(
        rng, [d for d in ("<f4", "<f8", ">f4", "|u1", "<i4", "<i8", "O", "", 7) if d != a["dtype"]]
    )
    return obj


def _array_shape(obj: dict[str, Any], rng: np.random.Generator) -> Any:
    a = obj_at(obj, pick(rng, _arrays(obj)) or ())
    if not is_array(a):
        return None
    shape = list(a["shape"])
    a["shape"] = pick(
        rng,
        [
            [*shape, 1],
            shape[:-1],
            [math.prod(shape)],
            [-1] * len(shape),
            [*shape[:-1], shape[-1] + 1] if shape else [1],
            ["a"] * len(shape),
            "3x3",
            None,
            [1.5] * len(shape),
            [True] * len(shape),
        ],
    )
    return obj


def _array_huge(obj: dict[str, Any], rng: np.random.Generator) -> Any:
    a = obj_at(obj, pick(rng, _arrays(obj)) or ())
    if not is_array(a):
        return None
    # declares gigabytes (over the 64 MiB limit); the data stays a few bytes
    a["shape"] = [1 << 16] * max(2, len(a["shape"]))
    a["data"] = b"\x00" * int(rng.integers(0, 64))
    return obj


def _array_not_map(obj: dict[str, Any], rng: np.random.Generator) -> Any:
    path = pick(rng, _arrays(obj))
    if path is None:
        return None
    a = obj_at(obj, path)
    set_at(
        obj,
        path,
        pick(
            rng,
            [
                [0.0, 1.0],
                a["data"],
                {**a, "order": "F"},
                {"dtype": a["dtype"], "shape": a["shape"]},
                "array",
            ],
        ),
    )
    return obj


def _missing_field(obj: dict[str, Any], rng: np.random.Generator) -> Any:
    model = BY_SCHEMA[obj["schema"]]
    required = [(f.alias or name,) for name, f in model.model_fields.items() if f.is_required()]
    paths = [p for p, _ in walk(obj) if isinstance(p[-1], str)]
    del_at(obj, pick(rng, required if required and rng.random() < 0.7 else paths))
    return obj


def _extra_field(obj: dict[str, Any], rng: np.random.Generator) -> Any:
    maps = [p for p, v in walk(obj) if isinstance(v, dict) and not is_array(v)]
    target = obj_at(obj, pick(rng, maps)) if maps and rng.random() < 0.5 else obj
    target[pick(rng, ["bogus", "x", "Schema", "__class__"])] = pick(rng, JUNK_VALUES)
    return obj


def _wrong_schema(obj: dict[str, Any], rng: np.random.Generator) -> Any:
    name, _, ver = str(obj["schema"]).partition("/")
    others = [m.SCHEMA for m in MESSAGES if obj["schema"] != m.SCHEMA]
    obj["schema"] = pick(
        rng,
        [
            "",
            "Bogus/1",
            f"{name}/{int(ver) + 1}",
            f"{name}/0",
            name,
            pick(rng, others),
            f"{name.lower()}/{ver}",
            1,
            None,
            obj["schema"].encode(),
        ],
    )
    return obj


def _no_schema(obj: dict[str, Any], rng: np.random.Generator) -> Any:
    del obj["schema"]
    return obj


def _deep_junk(obj: dict[str, Any], rng: np.random.Generator) -> Any:
    depth = int(rng.integers(20, 400))
    if rng.random() < 0.3:
        return deep(depth, rng)
    path, _ = pick(rng, [(p, v) for p, v in walk(obj) if p != ("schema",)])
    set_at(obj, path, deep(depth, rng))
    return obj


def _long_strings(obj: dict[str, Any], rng: np.random.Generator) -> Any:
    strings = [p for p, v in walk(obj) if isinstance(v, str) and p != ("schema",)]
    set_at(obj, pick(rng, strings), "y" * int(rng.integers(65, 5000)))
    return obj


def _out_of_range(obj: dict[str, Any], rng: np.random.Generator) -> Any:
    obj[pick(rng, ["seq", "frame_seq", "wall_time"])] = pick(rng, [-2, -(2**40), -1.0e9])
    return obj


MapMutation = Callable[[dict[str, Any], np.random.Generator], Any]
MAP_MUTATIONS: dict[str, MapMutation] = {
    "wrong_type": _wrong_type,
    "nan_inf": _nan_inf,
    "array_nonfinite": _array_nonfinite,
    "array_dtype": _array_dtype,
    "array_shape": _array_shape,
    "array_huge": _array_huge,
    "array_not_map": _array_not_map,
    "missing_field": _missing_field,
    "extra_field": _extra_field,
    "wrong_schema": _wrong_schema,
    "no_schema": _no_schema,
    "deep_junk": _deep_junk,
    "long_string": _long_strings,
    "out_of_range": _out_of_range,
}
BYTE_KINDS = ("random_bytes", "truncated", "bit_flips", "empty_map", "not_a_map")
KINDS = (*BYTE_KINDS, *MAP_MUTATIONS)


def packb(obj: object) -> bytes:
    """``msgpack.packb(obj)`` with its type (msgpack carries no annotations)."""
    payload: bytes = msgpack.packb(obj)
    return payload


def candidate(model: type[Message], kind: str, rng: np.random.Generator) -> bytes | None:
    """One mutated payload of ``kind`` from a valid ``model`` message (None: not
    applicable, e.g. an array mutation of a model without arrays)."""
    valid = encode(SAMPLES[model]())
    if kind == "random_bytes":
        return rng.bytes(int(rng.integers(0, 300)))
    if kind == "truncated":
        return valid[: int(rng.integers(0, len(valid)))]
    if kind == "bit_flips":
        b = bytearray(valid)
        for _ in range(int(rng.integers(1, 5))):
            b[int(rng.integers(len(b)))] ^= 1 << int(rng.integers(8))
        return bytes(b)
    if kind == "empty_map":
        return packb(pick(rng, [{}, {"schema": model.SCHEMA}]))
    if kind == "not_a_map":
        return packb(pick(rng, [[model.SCHEMA], 3, "map", None, True, 1.5, b"\x80"]))
    obj = msgpack.unpackb(valid, raw=False)
    out = MAP_MUTATIONS[kind](obj, rng)
    return None if out is None else msgpack.packb(out, use_bin_type=True)


def malformed(model: type[Message], n: int, seed: int) -> list[tuple[str, bytes]]:
    """``n`` payloads that ``decode(.., model)`` rejects, round-robin over the kinds.

    A mutation that happens to yield a valid message is dropped (on a command key it
    would be a real command); an exception other than WireError fails the test."""
    rng = np.random.default_rng(seed)
    out: list[tuple[str, bytes]] = []
    tries = 0
    while len(out) < n:
        kind = KINDS[tries % len(KINDS)]
        tries += 1
        assert tries < 20 * n + 100, f"{model.SCHEMA}: mutations keep producing valid messages"
        payload = candidate(model, kind, rng)
        if payload is None:
            continue
        try:
            decode(payload, model)
        except WireError:
            out.append((kind, payload))
    return out


# -- the codec: any mutation is rejected with a WireError or yields a valid message -------


def _msgpack_values() -> st.SearchStrategy[Any]:
    scalars = (
        st.none()
        | st.booleans()
        | st.integers(-(2**63), 2**64 - 1)
        | st.floats(allow_nan=True, allow_infinity=True)
        | st.text(max_size=12)
        | st.binary(max_size=24)
    )
    return st.recursive(
        scalars,
        lambda c: st.lists(c, max_size=4) | st.dictionaries(st.text(max_size=6), c, max_size=4),
        max_leaves=12,
    )


def _fully_valid(msg: Message, model: type[Message]) -> None:
    assert isinstance(msg, model)
    again = decode(encode(msg), model)  # what decodes also re-encodes and decodes
    assert encode(again) == encode(msg)


@settings(max_examples=400, deadline=None)
@given(st.sampled_from(list(MESSAGES)), st.data())
def test_structure_aware_fuzz_field_by_field(model: type[Message], data: st.DataObject) -> None:
    """Replace, delete or add one field anywhere in a valid wire map (array maps
    included) with any msgpack value: the outcome is a WireError or a valid message."""
    obj = msgpack.unpackb(encode(SAMPLES[model]()), raw=False)
    paths = [p for p, _ in walk(obj)]
    path = data.draw(st.sampled_from(paths))
    action = data.draw(st.sampled_from(["replace", "delete", "add"]))
    if action == "replace":
        set_at(obj, path, data.draw(_msgpack_values()))
    elif action == "delete":
        del_at(obj, path)
    else:
        parent = obj_at(obj, path[:-1])
        target = parent if isinstance(parent, dict) else obj
        target[data.draw(st.text(max_size=8))] = data.draw(_msgpack_values())
    try:
        msg = decode(msgpack.packb(obj, use_bin_type=True), model)
    except WireError:
        return
    _fully_valid(msg, model)


@settings(max_examples=300, deadline=None)
@given(st.sampled_from(list(MESSAGES)), st.sampled_from(KINDS), st.integers(0, 2**32 - 1))
def test_every_mutation_kind_is_a_wire_error_or_valid(
    model: type[Message], kind: str, seed: int
) -> None:
    payload = candidate(model, kind, np.random.default_rng(seed))
    if payload is None:
        return
    try:
        msg = decode(payload, model)
    except WireError:
        return
    _fully_valid(msg, model)


def test_the_generator_covers_every_kind_on_every_key() -> None:
    for key in KEYS:
        model = model_of(key)
        got = malformed(model, 3 * len(KINDS), seed=1)
        kinds = {k for k, _ in got}
        has_arrays = any(is_array(v) for _, v in walk(msgpack.unpackb(encode(SAMPLES[model]()))))
        want = set(KINDS) if has_arrays else set(KINDS) - {k for k in KINDS if "array" in k}
        assert want <= kinds, (key, want - kinds)


# -- the running stack -------------------------------------------------------------------


class LockstepStack(StackUnderTest):
    """The closed loop of one run under a supervisor, driven by a test (see
    :class:`tests.stack_harness.StackUnderTest` for the arguments and ``options``)."""

    def __init__(self, out: Path, procs: Procs, settings: RunSettings, **options: Any) -> None:
        super().__init__(out, procs, settings, **options)
        self.truth = self.bus.queue(SIM_TRUTH, maxlen=100_000)
        self.events = self.bus.queue(SIM_EVENTS, maxlen=10_000)
        self.bus.start()

    def drive(
        self, on_frame: Callable[[int], None] | None = None, wall_limit: float = 240.0
    ) -> tuple[list[tuple[int, float, float, float, float, int]], str]:
        """Send the goal, start the clock once the controller has it, and record truth
        rows ``(frame_seq, t, x, y, theta, collisions)`` until the scenario ends;
        ``on_frame(n)`` runs after each recorded frame. Returns (rows, end reason)."""
        self.send_goal()
        rows: list[tuple[int, float, float, float, float, int]] = []
        deadline = time.monotonic() + wall_limit
        last_resume = 0.0
        while True:
            now = time.monotonic()
            assert now < deadline, f"the run did not end within {wall_limit} s"
            if not rows and now - last_resume > 1.0:
                self.control.put(SimControl(action="resume"))
                last_resume = now
            for t in self.truth.drain():
                rows.append(
                    (t.frame_seq, t.stamp, t.robot.x, t.robot.y, t.robot.theta, t.collisions)
                )
                if on_frame is not None:
                    on_frame(t.frame_seq)
            for e in self.events.drain():
                if e.kind == "scenario_end":
                    # the simulator steps on after the end: cut the record at the truth
                    # of the step that ended it (frame e.frame_seq + 1), which may still
                    # be on its way, so both runs of a comparison end at the same frame
                    last = e.frame_seq + 1

                    def arrived(last: int = last) -> bool:
                        rows.extend(
                            (
                                t.frame_seq,
                                t.stamp,
                                t.robot.x,
                                t.robot.y,
                                t.robot.theta,
                                t.collisions,
                            )
                            for t in self.truth.drain()
                        )
                        return any(r[0] >= last for r in rows)

                    wait_for(arrived, 30.0, "the truth after the final step")
                    return [r for r in rows if r[0] <= last], e.reason
            self.bus.wait(0.1)


def run_settings(out: Path) -> RunSettings:
    # generous lockstep waits: the comparison is about data, and the test's own load
    # must not turn a slow step into a timed-out one (the defaults are 2 s and 1 s)
    return RunSettings(
        scenario="corridor",
        max_time=40.0,
        out=out,
        set={"simulator": {"lockstep_timeout": 20.0}, "controller": {"grid_wait": 20.0}},
    )


class Injector:
    """A raw zenoh session that publishes payloads as they are, reliably and blocking."""

    def __init__(self, endpoint: str, namespace: str = "semnav") -> None:
        self.session = zenoh.open(zenoh_config(BusConfig(connect=[endpoint])))
        self.namespace = namespace
        self.pubs: dict[str, Any] = {}

    def put(self, key: str, payload: bytes) -> None:
        pub = self.pubs.get(key)
        if pub is None:
            pub = self.pubs[key] = self.session.declare_publisher(
                f"{self.namespace}/{key}",
                congestion_control=zenoh.CongestionControl.BLOCK,
                reliability=zenoh.Reliability.RELIABLE,
            )
        pub.put(payload)

    def close(self) -> None:
        for p in self.pubs.values():
            p.undeclare()
        self.session.close()  # type: ignore[no-untyped-call]


def schedule(per_key: int, seed: int) -> list[tuple[str, str, bytes]]:
    """(key, kind, payload) for every key, shuffled so that each batch mixes keys."""
    items = [
        (key, kind, p)
        for i, key in enumerate(KEYS)
        for kind, p in malformed(model_of(key), per_key, seed + i)
    ]
    order = np.random.default_rng(seed).permutation(len(items))
    return [items[i] for i in order]


def bad_input_run(tmp_path: Path, procs: Procs, per_key: int) -> None:
    plan = schedule(per_key, seed=9)
    sent: dict[str, int] = dict.fromkeys(KEYS, 0)
    kinds: dict[str, int] = {}

    clean = LockstepStack(tmp_path / "clean", procs, run_settings(tmp_path / "clean"))
    try:
        ref, ref_end = clean.drive()
    finally:
        clean.close()
    assert ref_end == "goal_reached" and ref[-1][5] == 0 and len(ref) > 50
    batch = math.ceil(len(plan) / (0.6 * len(ref)))  # all sent over the first 60 % of frames

    stack = LockstepStack(tmp_path / "fuzz", procs, run_settings(tmp_path / "fuzz"))
    inj = Injector(stack.endpoint)
    try:
        first = {r["name"]: r["pid"] for r in stack.services()}
        # the observer stands in for a recorder or dashboard: it decodes every key
        for key in KEYS:
            if key not in ("sim/truth", "sim/events") and not key.startswith("status/"):
                stack.bus.latest(Topic(key, model_of(key)))
        # routes to every subscriber exist once the observer hears the status of all
        wait_for(
            lambda: all(b.peek() is not None for b in stack.statuses.values()),
            10.0,
            "every service's status",
        )
        pending = iter(plan)

        def inject(_frame: int) -> None:
            for key, kind, payload in (x for _, x in zip(range(batch), pending, strict=False)):
                inj.put(key, payload)
                sent[key] += 1
                kinds[kind] = kinds.get(kind, 0) + 1

        rows, end = stack.drive(inject)
        assert sum(1 for _ in pending) == 0, "the run ended before every payload was sent"

        # every payload is counted by every subscriber of its key, and nowhere else
        expected = {
            (svc, key): sent[key] if key in keys else 0
            for svc, keys in SUBSCRIPTIONS.items()
            for key in KEYS
        }

        def counted() -> bool:
            return all(
                stack.counter(svc, f"rejected.{key}") == n for (svc, key), n in expected.items()
            )

        try:
            wait_for(counted, 15.0, "the rejections in the services' status")
        finally:
            wrong = {
                k: (got, n)
                for k, n in expected.items()
                if (got := stack.counter(k[0], f"rejected.{k[1]}")) != n
            }
            print(
                f"bad input: {sum(sent.values())} payloads on {len(KEYS)} keys, "
                f"kinds {dict(sorted(kinds.items()))}; mismatched counters {wrong}"
            )
        for svc, keys in SUBSCRIPTIONS.items():
            assert stack.counter(svc, "rejected") == sum(sent[k] for k in keys), svc
            assert stack.counter(svc, "settings_rejected") == 0, svc  # none reached a node
            assert stack.counter(svc, "diag_rejected") == 0, svc
        for key in KEYS:  # the observer (a recorder or dashboard) rejects them too
            assert stack.bus.status.get(f"rejected.{key}") == sent[key], key
        assert sum(sent.values()) == len(plan) >= 20 * len(KEYS)

        # nothing crashed, nothing restarted
        rows_now = {r["name"]: r for r in stack.services()}
        for name, r in rows_now.items():
            assert r["restarts"] == 0 and r["alive"] and r["state"] == "running", r
            assert r["pid"] == first[name], name
    finally:
        inj.close()
        stack.close()

    # the robot did exactly what it did without the junk
    assert end == ref_end == "goal_reached"
    assert rows[-1][5] == 0
    assert [r[:2] for r in rows] == [r[:2] for r in ref]  # same frames at the same times
    dev = max(math.hypot(a[2] - b[2], a[3] - b[3]) for a, b in zip(rows, ref, strict=True))
    turn = max(abs(a[4] - b[4]) for a, b in zip(rows, ref, strict=True))
    print(
        f"bad input: {len(rows)} frames, largest deviation from the clean run {dev:.3g} m, "
        f"{turn:.3g} rad"
    )
    # lockstep repeats to the last few bits (floating-point reductions in the services
    # are not bit-stable across processes): 1 um and 1 urad, far inside the 1 mm asked
    assert dev < 1e-6 and turn < 1e-6


def test_malformed_payloads_on_every_key_change_nothing(tmp_path: Path, procs: Procs) -> None:
    bad_input_run(tmp_path, procs, per_key=120)


@pytest.mark.slow
def test_many_malformed_payloads_change_nothing(tmp_path: Path, procs: Procs) -> None:
    bad_input_run(tmp_path, procs, per_key=1000)
