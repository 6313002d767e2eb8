"""numpy arrays on the wire: ``{"dtype": str, "shape": [int], "data": bin}`` in C order.

An :class:`ArraySpec` is used as ``Annotated[np.ndarray, ArraySpec(...)]`` inside a
pydantic model. It validates an array once, when the message is built or decoded:

* from the wire (a map): the dtype string must equal the contract's dtype exactly, the
  shape must be a list of non-negative ints, the buffer length must match, and the
  total size must stay under the ``max_array_bytes`` limit passed in the validation
  context (default :data:`DEFAULT_MAX_ARRAY_BYTES`);
* from Python (an ``ndarray`` or nested sequence): it is converted to the contract
  dtype with a same-kind cast (e.g. float64 -> float32 is allowed, float -> int is not).

Decoded arrays are read-only views on the received buffer (possibly not aligned for
their dtype): copy before mutating.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from pydantic import GetCoreSchemaHandler, GetJsonSchemaHandler, ValidationInfo
from pydantic.json_schema import JsonSchemaValue
from pydantic_core import PydanticCustomError, core_schema

DEFAULT_MAX_ARRAY_BYTES = 64 * 1024 * 1024
"""Largest single array accepted from the wire unless a service configures another."""

_ARRAY_KEYS = frozenset({"dtype", "shape", "data"})


@dataclass(frozen=True)
class ArraySpec:
    """Contract for one array field.

    Args:
        dtype: numpy dtype string as it appears on the wire, e.g. ``"<f4"``.
        ndim: required number of dimensions.
        shape: optional fixed size per dimension (``None`` = any).
        finite: reject NaN and inf (float dtypes only).
        min_value: optional inclusive lower bound on every element.
    """

    dtype: str
    ndim: int
    shape: tuple[int | None, ...] | None = None
    finite: bool = True
    min_value: float | None = None

    def __get_pydantic_core_schema__(
        self, source: Any, handler: GetCoreSchemaHandler
    ) -> core_schema.CoreSchema:
        return core_schema.with_info_plain_validator_function(
            self._validate,
            serialization=core_schema.plain_serializer_function_ser_schema(
                self.to_wire, when_used="always"
            ),
        )

    def __get_pydantic_json_schema__(
        self, schema: core_schema.CoreSchema, handler: GetJsonSchemaHandler
    ) -> JsonSchemaValue:
        """The wire map as JSON Schema (what a recording stores as the field's schema).

        msgpack ``bin`` has no JSON type; ``data`` is described as a binary string.
        """
        dims: dict[str, Any] = {"type": "integer", "minimum": 0}
        shape: dict[str, Any] = {
            "type": "array",
            "minItems": self.ndim,
            "maxItems": self.ndim,
            "items": dims,
        }
        if self.shape is not None:
            shape["prefixItems"] = [dims if n is None else {"const": n} for n in self.shape]
        out: dict[str, Any] = {
            "type": "object",
            "properties": {
                "dtype": {"const": self.dtype},
                "shape": shape,
                "data": {
                    "type": "string",
                    "contentEncoding": "binary",
                    "description": "msgpack bin, C order",
                },
            },
            "required": ["dtype", "shape", "data"],
            "additionalProperties": False,
        }
        if self.min_value is not None:
            out["x-min-value"] = self.min_value
        if self.finite and np.dtype(self.dtype).kind == "f":
            out["x-finite"] = True
        return out

    # -- validation -------------------------------------------------------------------
    def _validate(self, value: Any, info: ValidationInfo) -> np.ndarray:
        limit = DEFAULT_MAX_ARRAY_BYTES
        if isinstance(info.context, dict):
            limit = int(info.context.get("max_array_bytes", limit))
        arr = self._from_wire(value, limit) if isinstance(value, dict) else self._from_py(value)
        self._check(arr, limit)
        return arr

    def _from_wire(self, value: dict[str, Any], limit: int) -> np.ndarray:
        if set(value) != _ARRAY_KEYS:
            raise PydanticCustomError(
                "array_map", "array map must have exactly the keys dtype, shape, data"
            )
        dtype, shape, data = value["dtype"], value["shape"], value["data"]
        if dtype != self.dtype:
            raise PydanticCustomError(
                "array_dtype",
                "dtype {got}, contract says {want}",
                {"got": dtype, "want": self.dtype},
            )
        if not isinstance(shape, list) or not all(
            isinstance(n, int) and not isinstance(n, bool) and n >= 0 for n in shape
        ):
            raise PydanticCustomError("array_shape", "shape must be a list of non-negative ints")
        if not isinstance(data, bytes | bytearray | memoryview):
            raise PydanticCustomError("array_data", "data must be msgpack bin")
        itemsize = np.dtype(self.dtype).itemsize
        count = 1
        for n in shape:
            count *= n
        if count * itemsize > limit:
            raise PydanticCustomError(
                "array_too_large",
                "array of {nbytes} bytes exceeds the limit of {limit}",
                {"nbytes": count * itemsize, "limit": limit},
            )
        if len(data) != count * itemsize:
            raise PydanticCustomError(
                "array_length",
                "data has {got} bytes, shape and dtype need {want}",
                {"got": len(data), "want": count * itemsize},
            )
        # a view into the payload starts wherever msgpack put the bin, so it may not be
        # aligned for its dtype: numpy handles that (measured: a copy to align the depth
        # of a 640x480 frame costs more than its consumers lose on unaligned loads); a
        # consumer that needs alignment copies (np.require(a, requirements="A"))
        return np.frombuffer(data, dtype=np.dtype(self.dtype)).reshape(shape)

    def _from_py(self, value: Any) -> np.ndarray:
        try:
            src = np.asarray(value)
        except (TypeError, ValueError) as exc:
            raise PydanticCustomError(
                "array_type", "not an array ({err})", {"err": str(exc)}
            ) from None
        want = np.dtype(self.dtype)
        if src.dtype == object or not np.can_cast(src.dtype, want, casting="same_kind"):
            raise PydanticCustomError(
                "array_dtype",
                "cannot cast {got} to contract dtype {want}",
                {"got": str(src.dtype), "want": self.dtype},
            )
        return np.ascontiguousarray(src, dtype=want)

    def _check(self, arr: np.ndarray, limit: int) -> None:
        if arr.nbytes > limit:
            raise PydanticCustomError(
                "array_too_large",
                "array of {nbytes} bytes exceeds the limit of {limit}",
                {"nbytes": arr.nbytes, "limit": limit},
            )
        if arr.ndim != self.ndim:
            raise PydanticCustomError(
                "array_ndim",
                "{got} dimensions, contract says {want}",
                {"got": arr.ndim, "want": self.ndim},
            )
        if self.shape is not None:
            for axis, (got, want) in enumerate(zip(arr.shape, self.shape, strict=True)):
                if want is not None and got != want:
                    raise PydanticCustomError(
                        "array_shape",
                        "size {got} on axis {axis}, contract says {want}",
                        {"got": got, "axis": axis, "want": want},
                    )
        if arr.size and _values_plainly_fine(arr, self.finite, self.min_value):
            return
        if arr.dtype.kind == "f" and self.finite and arr.size and not np.isfinite(arr).all():
            raise PydanticCustomError("array_finite", "contains NaN or inf")
        if self.min_value is not None and arr.size and arr.min() < self.min_value:
            raise PydanticCustomError("array_range", "values below {min}", {"min": self.min_value})

    # -- serialisation ------------------------------------------------------------------
    def to_wire(self, arr: np.ndarray) -> dict[str, Any]:
        """The contract's array map; the buffer is C order in the contract dtype.

        ``data`` is a byte view on the array, not a copy (msgpack packs it as bin), so
        pack the map before mutating the array.
        """
        a = np.ascontiguousarray(arr, dtype=np.dtype(self.dtype))
        data = a.data.cast("B") if a.size else b""
        return {"dtype": self.dtype, "shape": list(a.shape), "data": data}


_F32_MAX_BITS = np.uint32(0x7F7FFFFF)  # the bits of float32's largest finite value


def _values_plainly_fine(arr: np.ndarray, finite: bool, min_value: float | None) -> bool:
    """Whether one read of ``arr`` proves the finite and min-value checks pass.

    One read of ``arr`` that proves the finite and min-value checks pass (a False is
    no verdict: the exact checks then run and name what is wrong).

    * float32 with ``min_value == 0``: as uint32 bits, every value in [+0, largest
      finite] is at most 0x7F7FFFFF, and inf, NaN and anything with the sign bit are
      above it (so -0.0, which the exact check accepts, only takes the slow way);
    * other floats that must be finite: the sum of squares is finite only if every
      value is (a huge but finite array may overflow it: no verdict);
    * ints with a lower bound: the minimum.
    """
    kind = arr.dtype.kind
    if kind == "f":
        if not finite:
            return False
        if arr.dtype == np.float32 and min_value == 0.0 and arr.flags.c_contiguous:
            return bool(arr.view(np.uint32).max() <= _F32_MAX_BITS)
        if min_value is not None:
            return False
        flat = arr.reshape(-1)
        with np.errstate(over="ignore", invalid="ignore"):
            return bool(np.isfinite(np.dot(flat, flat)))
    if min_value is None:
        return True
    return bool(arr.min() >= min_value)
