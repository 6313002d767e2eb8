"""Codec round-trips and rejection of bad payloads, for every message model."""

from __future__ import annotations

import contextlib
import math
from typing import Any

import msgpack
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from schemas import MESSAGES, Message, WireError, decode, decode_any, encode
from schemas.arrays import ArraySpec
from schemas.codec import decode_plain, encode_into, to_wire, unpack, unpack_views
from schemas.messages import CbfGrid, Frame, ObjectLibrary, VelocityCommand
from tests.schemas.samples import SAMPLES

MODELS = list(MESSAGES)


def equal(a: Any, b: Any) -> bool:
    if isinstance(a, np.ndarray):
        return isinstance(b, np.ndarray) and a.dtype == b.dtype and np.array_equal(a, b)
    if isinstance(a, Message | dict):
        da = a.__dict__ if isinstance(a, Message) else a
        db = b.__dict__ if isinstance(b, Message) else b
        return da.keys() == db.keys() and all(equal(da[k], db[k]) for k in da)
    if hasattr(a, "__dict__") and hasattr(b, "__dict__"):
        return equal(a.__dict__, b.__dict__)
    if isinstance(a, list):
        return len(a) == len(b) and all(equal(x, y) for x, y in zip(a, b, strict=True))
    return bool(a == b)


def wire(model: type[Message]) -> dict[str, Any]:
    unpacked = msgpack.unpackb(encode(SAMPLES[model]()), raw=False)
    assert isinstance(unpacked, dict)
    return unpacked


def arrays_in(obj: Any, path: str = "") -> list[str]:
    """Dotted paths of every array map inside an unpacked message."""
    out = []
    if isinstance(obj, dict):
        if set(obj) == {"dtype", "shape", "data"}:
            return [path]
        for k, v in obj.items():
            out += arrays_in(v, f"{path}.{k}" if path else k)
    elif isinstance(obj, list):
        for i, v in enumerate(obj):
            out += arrays_in(v, f"{path}.{i}")
    return out


def get(obj: Any, path: str) -> Any:
    for p in path.split("."):
        obj = obj[int(p)] if isinstance(obj, list) else obj[p]
    return obj


def put(obj: Any, path: str, value: Any) -> None:
    *head, last = path.split(".")
    parent = get(obj, ".".join(head)) if head else obj
    if isinstance(parent, list):
        parent[int(last)] = value
    else:
        parent[last] = value


def reject(model: type[Message], obj: Any) -> WireError:
    with pytest.raises(WireError) as err:
        decode(msgpack.packb(obj, use_bin_type=True), model)
    return err.value


@pytest.mark.parametrize("model", MODELS, ids=lambda m: m.SCHEMA)
def test_round_trip(model: type[Message]) -> None:
    msg = SAMPLES[model]()
    back = decode(encode(msg), model)
    assert equal(msg, back)
    assert back.schema_ == model.SCHEMA
    assert decode_any(encode(msg)).__class__ is model


@pytest.mark.parametrize("model", MODELS, ids=lambda m: m.SCHEMA)
def test_plain_msgpack_reads_the_wire(model: type[Message]) -> None:
    """An outside client with only msgpack and numpy decodes every field."""
    msg = SAMPLES[model]()
    obj = msgpack.unpackb(encode(msg), raw=False)
    assert isinstance(obj, dict) and all(isinstance(k, str) for k in obj)
    assert obj["schema"] == model.SCHEMA
    for k, t in {
        "seq": int,
        "stamp": float,
        "frame_seq": int,
        "wall_time": float,
        "source": str,
    }.items():
        assert isinstance(obj[k], t), k
    for path in arrays_in(obj):
        m = get(obj, path)
        a = np.frombuffer(m["data"], dtype=np.dtype(m["dtype"])).reshape(m["shape"])
        expected = get(to_wire(msg), path)
        assert m["dtype"] == expected["dtype"]
        np.testing.assert_array_equal(
            a, np.frombuffer(expected["data"], m["dtype"]).reshape(expected["shape"])
        )


@pytest.mark.parametrize("model", MODELS, ids=lambda m: m.SCHEMA)
def test_wrong_schema_and_version(model: type[Message]) -> None:
    obj = wire(model)
    name, _, version = model.SCHEMA.partition("/")
    obj["schema"] = f"{name}/{int(version) + 1}"
    assert reject(model, obj).field == "schema"
    obj["schema"] = "Other/1"
    assert reject(model, obj).field == "schema"
    del obj["schema"]
    assert reject(model, obj).field == "schema"


@pytest.mark.parametrize("model", MODELS, ids=lambda m: m.SCHEMA)
def test_missing_and_extra_fields(model: type[Message]) -> None:
    required = [n for n, f in model.model_fields.items() if f.is_required()]
    for name in required:
        obj = wire(model)
        key = model.model_fields[name].alias or name
        del obj[key]
        err = reject(model, obj)
        assert err.field == key and "required" in err.reason.lower()
    obj = wire(model)
    obj["surprise"] = 1
    assert reject(model, obj).field == "surprise"


@pytest.mark.parametrize("model", MODELS, ids=lambda m: m.SCHEMA)
def test_header_types(model: type[Message]) -> None:
    for key, bad in [
        ("seq", True),
        ("seq", "3"),
        ("seq", -1),
        ("stamp", "1.0"),
        ("stamp", math.nan),
        ("wall_time", math.inf),
        ("source", 3),
    ]:
        obj = wire(model)
        obj[key] = bad
        assert reject(model, obj).field == key, (key, bad)


@pytest.mark.parametrize("model", [m for m in MODELS if arrays_in(wire(m))], ids=lambda m: m.SCHEMA)
def test_bad_arrays(model: type[Message]) -> None:
    for path in arrays_in(wire(model)):
        base = get(wire(model), path)
        dt = np.dtype(base["dtype"])
        cases: list[dict[str, Any]] = [
            {**base, "dtype": "<f8" if dt != np.dtype("<f8") else "<f4"},  # wrong dtype
            {**base, "data": base["data"][:-1]},  # truncated buffer
            {**base, "shape": [*base["shape"], 1]},  # wrong ndim
            {**base, "shape": "4x4"},  # wrong type
            {"dtype": base["dtype"], "shape": base["shape"]},  # missing data
        ]
        if dt.kind == "f":
            a = np.frombuffer(base["data"], dt).copy()
            a[0] = np.nan
            cases.append({**base, "data": a.tobytes()})
        for case in cases:
            obj = wire(model)
            put(obj, path, case)
            assert reject(model, obj).field.startswith(path), (path, case.get("dtype"))


def test_array_size_limit_is_enforced_before_allocation() -> None:
    obj = wire(Frame)
    obj["depth"] = {"dtype": "<f4", "shape": [100000, 100000], "data": b""}
    err = reject(Frame, obj)
    assert err.field == "depth" and "exceeds the limit" in err.reason
    small = msgpack.packb(wire(Frame), use_bin_type=True)
    with pytest.raises(WireError, match="exceeds the limit"):
        decode(small, Frame, max_array_bytes=16)


def test_shapes_must_agree_across_fields() -> None:
    obj = wire(Frame)
    obj["depth"] = ArraySpec("<f4", 2).to_wire(np.ones((3, 3), np.float32))
    assert reject(Frame, obj).field == "depth"
    obj = wire(CbfGrid)
    obj["object_id"] = ArraySpec("<i4", 2).to_wire(np.zeros((2, 2), np.int32))
    assert reject(CbfGrid, obj).field == "object_id"
    obj = wire(ObjectLibrary)
    obj["objects"][0]["tsdf"]["weight"] = ArraySpec("<f4", 3).to_wire(np.ones((1, 1, 1)))
    assert reject(ObjectLibrary, obj).field == "objects.0.tsdf.weight"


def test_value_ranges() -> None:
    obj = wire(ObjectLibrary)
    obj["objects"][0]["consistency"] = 1.5
    assert reject(ObjectLibrary, obj).field == "objects.0.consistency"
    obj = wire(VelocityCommand)
    obj["status"] = "driving"
    assert reject(VelocityCommand, obj).field == "status"


@pytest.mark.parametrize(
    "payload",
    [b"", b"\xc1", b"\x93\x01\x02\x03", b"\x81\xa1a", msgpack.packb([1, 2]), msgpack.packb({1: 2})],
)
def test_garbage_payloads(payload: bytes) -> None:
    for model in MODELS:
        with pytest.raises(WireError) as err:
            decode(payload, model)
        assert err.value.field in ("<payload>", "schema")


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=512))
def test_fuzz_random_bytes_only_raise_wire_error(data: bytes) -> None:
    for model in MODELS:
        with contextlib.suppress(WireError):
            decode(data, model)


def truncated_and_flipped(model: type[Message], data: st.DataObject) -> bytes:
    """The sample of ``model`` encoded, cut at a drawn length, up to 4 drawn bytes flipped."""
    payload = bytearray(encode(SAMPLES[model]()))
    cut = data.draw(st.integers(0, len(payload)))
    flips = data.draw(st.lists(st.integers(0, max(0, cut - 1)), max_size=4))
    mutated = payload[:cut]
    for i in flips:
        if mutated:
            mutated[i] ^= 0xFF
    return bytes(mutated)


@settings(max_examples=200, deadline=None)
@given(st.sampled_from(MODELS), st.data())
def test_fuzz_truncated_and_flipped_payloads(model: type[Message], data: st.DataObject) -> None:
    mutated = truncated_and_flipped(model, data)
    try:
        msg = decode(mutated, model)
    except WireError:
        return
    assert isinstance(msg, model)  # a surviving payload still validates completely


# -- the fast paths against the plain ones ----------------------------------------------


def outcome(decoder: Any, payload: bytes, model: type[Message]) -> tuple[str, Any]:
    try:
        return "ok", decoder(payload, model)
    except WireError as exc:
        return "error", (exc.field, exc.reason)


@pytest.mark.parametrize("model", MODELS, ids=lambda m: m.SCHEMA)
def test_encoder_writes_the_bytes_of_plain_msgpack(model: type[Message]) -> None:
    msg = SAMPLES[model]()
    assert encode(msg) == msgpack.packb(to_wire(msg), use_bin_type=True)
    buf = bytearray(b"left over from a longer message" * 1000)
    encode_into(msg, buf)
    assert bytes(buf) == encode(msg)


@pytest.mark.parametrize("model", MODELS, ids=lambda m: m.SCHEMA)
def test_fast_decoder_equals_plain_and_views_the_payload(model: type[Message]) -> None:
    payload = encode(SAMPLES[model]())
    fast, plain = decode(payload, model), decode_plain(payload, model)
    assert equal(fast, plain)
    views = unpack_views(payload, model)
    if not arrays_in(wire(model)):
        assert views is None  # nothing to gain: the plain decoder serves it
        return
    assert views is not None and equal(views, unpack(payload))
    for path in arrays_in(views):
        data = get(views, path)["data"]
        assert isinstance(data, memoryview) and data.obj is payload  # no copy
    frame_like = [getattr(fast, n) for n in ("depth", "h", "states") if hasattr(fast, n)]
    for arr in frame_like:
        assert not arr.flags.writeable


@pytest.mark.parametrize("model", [m for m in MODELS if arrays_in(wire(m))], ids=lambda m: m.SCHEMA)
def test_fast_decoder_gives_the_plain_errors(model: type[Message]) -> None:
    """Every mutation the plain tests reject is rejected with the same field and reason."""
    cases: list[dict[str, Any]] = []
    for name, f in model.model_fields.items():
        obj = wire(model)
        if f.is_required():
            del obj[f.alias or name]
            cases.append(obj)
    obj = wire(model)
    obj["surprise"] = 1
    cases.append(obj)
    for path in arrays_in(wire(model)):
        base = get(wire(model), path)
        for bad in (
            {**base, "data": "text"},
            {**base, "extra": 1},
            [1, 2, 3],
            7,
            {"dtype": base["dtype"], "shape": base["shape"]},
            {**base, "data": base["data"][:-1]},
        ):
            obj = wire(model)
            put(obj, path, bad)
            cases.append(obj)
    for obj in cases:
        payload = msgpack.packb(obj, use_bin_type=True)
        assert outcome(decode, payload, model) == outcome(decode_plain, payload, model)


@settings(max_examples=200, deadline=None)
@given(st.sampled_from([m for m in MODELS if arrays_in(wire(m))]), st.data())
def test_fuzz_fast_and_plain_decoders_agree(model: type[Message], data: st.DataObject) -> None:
    mutated = truncated_and_flipped(model, data)
    fast = outcome(decode, mutated, model)
    plain = outcome(decode_plain, mutated, model)
    assert fast[0] == plain[0]
    if fast[0] == "ok":
        assert equal(fast[1], plain[1])
    else:
        assert fast[1] == plain[1]


@pytest.mark.parametrize(
    "spec",
    [
        ArraySpec("<f4", 1, min_value=0.0),
        ArraySpec("<f4", 1),
        ArraySpec("<f8", 1),
        ArraySpec("<i4", 1, min_value=-1),
        ArraySpec("<f4", 1, finite=False),
    ],
    ids=lambda s: f"{s.dtype}-{s.min_value}-{s.finite}",
)
def test_one_pass_value_check_agrees_with_the_exact_checks(spec: ArraySpec) -> None:
    """The one-read shortcut never passes what the exact checks refuse."""
    rng = np.random.default_rng(0)
    dt = np.dtype(spec.dtype)
    specials = (
        [0.0, -0.0, 1.0, -1.0, -2.0, np.inf, -np.inf, np.nan, 3.0e38, -3.0e38]
        if dt.kind == "f"
        else [0, -1, -2, 5, np.iinfo(dt).max, np.iinfo(dt).min]
    )
    for _ in range(300):
        n = int(rng.integers(1, 6))
        a = np.asarray(rng.choice(np.asarray(specials, dtype=dt), n), dtype=dt)
        exact_ok = True
        if dt.kind == "f" and spec.finite and not np.isfinite(a).all():
            exact_ok = False
        if spec.min_value is not None and a.min() < spec.min_value:
            exact_ok = False
        wire_map = spec.to_wire(a)
        try:
            spec._validate(wire_map, info=type("I", (), {"context": None})())
            got_ok = True
        except Exception:
            got_ok = False
        assert got_ok == exact_ok, a


@pytest.mark.parametrize("model", MODELS, ids=lambda m: m.SCHEMA)
def test_decoded_arrays_are_read_only_and_usable_unaligned(model: type[Message]) -> None:
    """A bin sits wherever msgpack puts it, so a view may be unaligned for its dtype; it is
    read-only, and numpy computes on it as on an aligned copy."""
    msg = decode(encode(SAMPLES[model]()), model)
    found = 0

    def walk(obj: Any) -> None:
        nonlocal found
        if isinstance(obj, np.ndarray):
            found += 1
            assert not obj.flags.writeable
            aligned = np.require(obj, requirements="A")
            assert aligned.flags.aligned
            assert np.array_equal(obj * 2, aligned * 2) and obj.sum() == aligned.sum()
        elif isinstance(obj, list):
            for v in obj:
                walk(v)
        elif hasattr(obj, "__dict__"):
            for v in obj.__dict__.values():
                walk(v)

    walk(msg)
    assert found == len(arrays_in(wire(model)))
