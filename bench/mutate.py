"""Mutations of valid protocol frames, for fuzzing: pure functions of a frame and a seeded
random generator (the same seed gives the same attack)."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import msgpack
import numpy as np

from pliant.shared.protocol.codec import MAX_MESSAGE_BYTES

Rng = np.random.Generator


def bit_flips(frame: bytes, rng: Rng) -> bytes:
    """1 to 8 random bits of the frame inverted."""
    out = bytearray(frame)
    for _ in range(int(rng.integers(1, 9))):
        i = int(rng.integers(len(out)))
        out[i] ^= 1 << int(rng.integers(8))
    return bytes(out)


def _map(frame: bytes) -> dict[Any, Any] | None:
    try:
        m = msgpack.unpackb(frame, raw=False, strict_map_key=False)
    except Exception:
        return None
    return m if isinstance(m, dict) and len(m) >= 2 else None


def field_swap(frame: bytes, rng: Rng) -> bytes:
    """Two fields of the frame's map trade values."""
    m = _map(frame)
    if m is None:
        return bit_flips(frame, rng)
    keys = list(m)
    a, b = rng.choice(len(keys), 2, replace=False)
    m[keys[a]], m[keys[b]] = m[keys[b]], m[keys[a]]
    return bytes(msgpack.packb(m, use_bin_type=True))


def random_value(rng: Rng, depth: int = 0) -> Any:
    """A random msgpack value: nil, bools, extreme ints and floats (NaN, inf), strings,
    bytes, lists, maps."""
    kinds = 9 if depth < 3 else 6
    k = int(rng.integers(kinds))
    if k == 0:
        return None
    if k == 1:
        return bool(rng.integers(2))
    if k == 2:
        ints = [0, -1, 1, 2**31, -(2**63), 2**64 - 1, int(rng.integers(-1_000_000, 1_000_000))]
        return ints[int(rng.integers(len(ints)))]
    if k == 3:
        floats = [np.nan, np.inf, -np.inf, 1e308, -0.0, 1e-320, float(rng.normal())]
        return floats[int(rng.integers(len(floats)))]
    if k == 4:
        return "".join(chr(int(c)) for c in rng.integers(0, 0x2FFF, int(rng.integers(0, 40))))
    if k == 5:
        return rng.bytes(int(rng.integers(0, 64)))
    if k in (6, 7):
        return [random_value(rng, depth + 1) for _ in range(int(rng.integers(0, 5)))]
    return {str(random_value(rng, 3)): random_value(rng, depth + 1) for _ in range(3)}


def random_field(frame: bytes, rng: Rng) -> bytes:
    """One field of the frame's map (the type tag included) replaced by a random value."""
    m = _map(frame)
    if m is None:
        return bit_flips(frame, rng)
    keys = list(m)
    m[keys[int(rng.integers(len(keys)))]] = random_value(rng)
    return bytes(msgpack.packb(m, use_bin_type=True))


def truncation(frame: bytes, rng: Rng) -> bytes:
    """The frame cut short (possibly to nothing)."""
    return frame[: int(rng.integers(len(frame)))]


def oversize(frame: bytes, rng: Rng) -> bytes:
    """A map with the frame's fields and a pad field that takes it past the protocol's
    frame limit (up to twice it)."""
    m = _map(frame) or {"t": "Upstream"}
    m["pad"] = b"\0" * int(rng.integers(MAX_MESSAGE_BYTES, 2 * MAX_MESSAGE_BYTES))
    return bytes(msgpack.packb(m, use_bin_type=True))


def deep_nesting(frame: bytes, rng: Rng) -> bytes:
    """Lists nested 100 to 100 000 deep, alone or as a field's value (raw bytes: msgpack's
    own packer refuses such depth)."""
    depth = int(10 ** rng.uniform(2, 5))
    nested = b"\x91" * depth + b"\xc0"
    if rng.integers(2):
        return nested
    return b"\x82\xa1t\xa8Upstream\xa5first" + nested


MUTATIONS: dict[str, Callable[[bytes, Rng], bytes]] = {
    "bit_flips": bit_flips,
    "field_swap": field_swap,
    "random_field": random_field,
    "truncation": truncation,
    "oversize": oversize,
    "deep_nesting": deep_nesting,
}
WEIGHTS = np.array([0.3, 0.15, 0.25, 0.15, 0.05, 0.1])


def mutate(frame: bytes, rng: Rng) -> tuple[str, bytes]:
    """A random mutation of `frame`: (its name, the bytes)."""
    name = str(rng.choice(list(MUTATIONS), p=WEIGHTS))
    return name, MUTATIONS[name](frame, rng)
