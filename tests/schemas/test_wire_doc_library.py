"""docs/wire.md's plain-msgpack library client rebuilds what LibraryAssembler rebuilds."""

from __future__ import annotations

import re
import time
from pathlib import Path
from typing import Any

import msgpack
import numpy as np
import pytest

from schemas.codec import decode, encode
from schemas.library import LibraryAssembler, LibraryGapError, key_library
from schemas.messages import LibraryRequest, ObjectLibraryDelta
from tests.schemas.samples import library

WIRE_MD = Path(__file__).resolve().parents[2] / "docs" / "wire.md"


def doc_client() -> dict[str, Any]:
    """The functions of the wire.md example (everything before it opens a session)."""
    text = WIRE_MD.read_text()
    section = text[text.index("## Rebuilding the library") :]
    (code,) = re.findall(r"```python\n(.*?)```", section, re.S)[:1]
    code = code[: code.index("session = zenoh.open")]
    put: list[tuple[str, bytes]] = []
    env: dict[str, Any] = {
        "msgpack": msgpack,
        "np": np,
        "time": time,
        "array": lambda m: np.frombuffer(m["data"], np.dtype(m["dtype"])).reshape(m["shape"]),
        "session": type("S", (), {"put": staticmethod(lambda k, p: put.append((k, p)))})(),
        "put": put,
    }
    exec(code, env)
    return env


class Sample:
    def __init__(self, payload: bytes) -> None:
        self.payload = type("P", (), {"to_bytes": lambda _self: payload})()


def test_the_documented_client_rebuilds_and_requests(capsys: pytest.CaptureFixture[str]) -> None:
    env = doc_client()
    key = key_library(library(), "s")
    delta = key.model_copy(
        update={
            "key": False,
            "seq": 1,
            "objects": [o.model_copy(update={"tsdf": None}) for o in key.objects],
        }
    )
    # a delta before any key library: the client asks, with a LibraryRequest/1 that decodes
    env["on_library"](Sample(encode(delta)))
    ((k, payload),) = env["put"]
    assert k == "semnav/mapper/library_request"
    assert decode(payload, LibraryRequest).reason.startswith("no key library")
    capsys.readouterr()
    env["on_library"](Sample(encode(key)))
    env["on_library"](Sample(encode(delta.model_copy(update={"seq": 2}))))
    printed = capsys.readouterr().out.splitlines()
    assert printed == ["3 drawer_wheeled 0.67 (4, 3, 2)"] * 2
    # a version it does not hold: a request, as LibraryAssembler raises
    moved = delta.model_copy(
        update={"seq": 3, "objects": [delta.objects[0].model_copy(update={"tsdf_version": 9})]}
    )
    env["on_library"](Sample(encode(moved)))
    assert "TSDF 9 not held" in decode(env["put"][-1][1], LibraryRequest).reason
    a = LibraryAssembler()
    a.feed(decode(encode(key), ObjectLibraryDelta))
    with pytest.raises(LibraryGapError):
        a.feed(decode(encode(moved), ObjectLibraryDelta))
