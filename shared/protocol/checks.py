"""Field checks shared by the message constructors: each returns the value, normalised,
or raises ProtocolError with a code and a message that names the field."""

from __future__ import annotations

import math
import unicodedata
from collections.abc import Mapping
from typing import Any

import numpy as np
import numpy.typing as npt

from pliant.shared.errors import ProtocolError
from pliant.shared.protocol.codes import ErrorCode

Array = npt.NDArray[np.float64]

MAX_JSON_DEPTH = 32


def check_int(value: object, field: str, lo: int, hi: int) -> int:
    if type(value) is not int:
        raise ProtocolError(ErrorCode.BAD_TYPE, f"{field} must be an integer")
    if not lo <= value <= hi:
        raise ProtocolError(ErrorCode.OUT_OF_RANGE, f"{field}={value} outside {lo}..{hi}")
    return value


def check_float(value: object, field: str, lo: float = -math.inf, hi: float = math.inf) -> float:
    """A finite number (an integer is accepted: JavaScript encoders write 1.0 as 1)."""
    if type(value) not in (int, float):
        raise ProtocolError(ErrorCode.BAD_TYPE, f"{field} must be a number")
    x = float(value)  # type: ignore[arg-type]
    if not math.isfinite(x):
        raise ProtocolError(ErrorCode.NOT_FINITE, f"{field} is not finite")
    if not lo <= x <= hi:
        raise ProtocolError(ErrorCode.OUT_OF_RANGE, f"{field}={x} outside [{lo}, {hi}]")
    return x


def check_bool(value: object, field: str) -> bool:
    if type(value) is not bool:
        raise ProtocolError(ErrorCode.BAD_TYPE, f"{field} must be a boolean")
    return value


def check_str(value: object, field: str, lo: int, hi: int, printable: bool = False) -> str:
    """A string of lo..hi characters; `printable` also rules out control characters."""
    if not isinstance(value, str):
        raise ProtocolError(ErrorCode.BAD_TYPE, f"{field} must be a string")
    if not lo <= len(value) <= hi:
        raise ProtocolError(
            ErrorCode.OUT_OF_RANGE, f"{field} has {len(value)} characters, not {lo}..{hi}"
        )
    if printable and any(unicodedata.category(c) == "Cc" for c in value):
        raise ProtocolError(ErrorCode.OUT_OF_RANGE, f"{field} contains control characters")
    return value


def check_opt_str(value: object, field: str, lo: int, hi: int) -> str | None:
    return None if value is None else check_str(value, field, lo, hi)


def check_hex_hash(value: object, field: str) -> str:
    """A SHA-256 digest as 64 lowercase hexadecimal digits."""
    text = check_str(value, field, 64, 64)
    if any(c not in "0123456789abcdef" for c in text):
        raise ProtocolError(ErrorCode.OUT_OF_RANGE, f"{field} is not lowercase hexadecimal")
    return text


def check_choice(value: object, field: str, choices: tuple[str, ...]) -> str:
    if type(value) is not str:
        raise ProtocolError(ErrorCode.BAD_TYPE, f"{field} must be a string")
    if value not in choices:
        raise ProtocolError(ErrorCode.OUT_OF_RANGE, f"{field}={value!r} not one of {choices}")
    return value


def check_tuple(value: object, field: str, hi: int) -> tuple[Any, ...]:
    if not isinstance(value, list | tuple):
        raise ProtocolError(ErrorCode.BAD_TYPE, f"{field} must be a list")
    if len(value) > hi:
        raise ProtocolError(ErrorCode.TOO_LARGE, f"{field} has {len(value)} items, max {hi}")
    return tuple(value)


def check_array(
    value: object,
    field: str,
    shape: tuple[int | None, ...],
    lo: float = -math.inf,
    hi: float = math.inf,
) -> Array:
    """A read-only float64 copy of `value`, of `shape` (None: any size), finite, in [lo, hi]."""
    if not isinstance(value, np.ndarray | list | tuple):
        raise ProtocolError(ErrorCode.BAD_TYPE, f"{field} must be an array")
    try:
        arr = np.array(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ProtocolError(ErrorCode.BAD_TYPE, f"{field} is not an array of numbers") from exc
    if arr.ndim != len(shape) or any(
        want is not None and got != want for got, want in zip(arr.shape, shape, strict=True)
    ):
        want_text = "(" + ", ".join("*" if s is None else str(s) for s in shape) + ")"
        raise ProtocolError(ErrorCode.BAD_SHAPE, f"{field} has shape {arr.shape}, not {want_text}")
    if not np.all(np.isfinite(arr)):
        raise ProtocolError(ErrorCode.NOT_FINITE, f"{field} contains NaN or infinity")
    if arr.size and (float(arr.min()) < lo or float(arr.max()) > hi):
        raise ProtocolError(ErrorCode.OUT_OF_RANGE, f"{field} has values outside [{lo}, {hi}]")
    arr.flags.writeable = False
    return arr


def check_unit_quaternions(q: Array, field: str, tolerance: float = 0.01) -> None:
    """Rows of q (..., 4) have norm 1 +- tolerance."""
    norms = np.linalg.norm(q, axis=-1)
    if norms.size and float(np.abs(norms - 1.0).max()) > tolerance:
        raise ProtocolError(ErrorCode.OUT_OF_RANGE, f"{field} are not unit quaternions")


def check_json(value: object, field: str, depth: int = 0) -> None:
    """A JSON-like value: str, int, finite float, bool, None, list, str-keyed map."""
    if depth > MAX_JSON_DEPTH:
        raise ProtocolError(ErrorCode.TOO_LARGE, f"{field} nests deeper than {MAX_JSON_DEPTH}")
    if value is None or type(value) in (str, int, bool):
        return
    if type(value) is float:
        if not math.isfinite(value):  # type: ignore[arg-type]
            raise ProtocolError(ErrorCode.NOT_FINITE, f"{field} contains NaN or infinity")
        return
    if isinstance(value, list | tuple):
        for i, item in enumerate(value):
            check_json(item, f"{field}[{i}]", depth + 1)
        return
    if isinstance(value, Mapping):
        for key, item in value.items():
            if type(key) is not str:
                raise ProtocolError(ErrorCode.BAD_TYPE, f"{field} has a key that is not a string")
            check_json(item, f"{field}.{key}", depth + 1)
        return
    raise ProtocolError(ErrorCode.BAD_TYPE, f"{field} holds a {type(value).__name__}")
