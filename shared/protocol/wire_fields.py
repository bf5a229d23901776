"""What every message's codec shares: the frame's map, its fields as a decoder reads
them (`Fields` rejects those nobody read), and numpy arrays as msgpack bin."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import numpy.typing as npt

from pliant.shared.errors import ProtocolError
from pliant.shared.protocol.codes import ErrorCode
from pliant.shared.protocol.messages import Message

Array = npt.NDArray[np.float64]
Wire = dict[str, Any]
Commit = Callable[[], None] | None
"""What a stream-coded message does to its stream's history once the whole frame is
encoded or decoded (None for the others)."""
Decoded = tuple[Message, Commit]
"""What a field decoder returns: the message, and what it commits to its stream."""


def to_bin(values: Array | list[int], dtype: str) -> bytes:
    return np.ascontiguousarray(values, dtype=dtype).tobytes()


def from_bin(value: object, field: str, dtype: str, count: int) -> Array:
    if type(value) is not bytes:
        raise ProtocolError(ErrorCode.BAD_TYPE, f"{field} must be bin")
    size = np.dtype(dtype).itemsize
    if len(value) != count * size:
        raise ProtocolError(
            ErrorCode.BAD_SHAPE, f"{field} has {len(value)} bytes, expected {count * size}"
        )
    out: Array = np.frombuffer(value, dtype=dtype).astype(np.float64)
    return out


def as_bytes(value: object, field: str) -> bytes:
    if type(value) is not bytes:
        raise ProtocolError(ErrorCode.BAD_TYPE, f"{field} must be bin")
    return value


def put_optional(wire: Wire, name: str, value: object) -> None:
    if value is not None:
        wire[name] = value


class Fields:
    """The fields of one frame; `done` rejects any that nobody read."""

    def __init__(self, wire: dict[Any, Any], type_name: str):
        self._wire = wire
        self._type = type_name
        self._seen = {"t", "v"}

    def get(self, name: str) -> Any:
        if name not in self._wire:
            raise ProtocolError(ErrorCode.MALFORMED, f"{self._type}.{name} is missing")
        self._seen.add(name)
        return self._wire[name]

    def opt(self, name: str, default: Any = None) -> Any:
        self._seen.add(name)
        value = self._wire.get(name, default)
        return default if value is None else value

    def done(self) -> None:
        extra = sorted(str(k) for k in self._wire if k not in self._seen)
        if extra:
            raise ProtocolError(ErrorCode.MALFORMED, f"{self._type} has unknown fields {extra}")
