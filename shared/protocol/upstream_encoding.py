"""The compact encoding of an Upstream batch's arrays: fixed point, predicted along time,
Rice-coded.

Each array (n, k) of a batch (n records of k values) is coded on its own:

1. Fixed point: q = floor(x * 2^bits + 0.5), an integer with |q| < 2^24. The step is
   2^-bits (rad or m for targets, N m for torques, rad/s or m/s for velocities); the
   reconstruction error is at most half a step.
2. Prediction along time, per column, of order p (0, 1 or 2): row i is predicted from
   rows i-1 and i-2 with order min(i, p):
       r[0] = q[0];  r[1] = q[1] - q[0];  r[i] = q[i] - 2 q[i-1] + q[i-2]   (p = 2)
3. Zigzag (0, -1, 1, -2 -> 0, 1, 2, 3) and Rice coding (`rice`), row-major, with one Rice
   parameter per row group: rows 0 .. p-1 each a group of their own, rows p .. n-1 one
   group. Smooth signals give small second differences, so most values cost 2-4 bits.
   Columns whose residuals are all zero (joints that do not move) are left out behind a
   mask of the columns when that is shorter (`masked`).

A batch either starts afresh (a key batch: row 0 is absolute) or continues the previous
batch of the same stream (a delta batch: rows 0 and 1 are predicted from the previous
batch's last two rows, so every row is a second difference). A WebSocket delivers frames
in order and without loss, so both ends hold the same `UpstreamHistory`; a delta batch
saves the costly absolute row (about a third of the bytes at 10 records per batch).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from typing import TypeVar

import numpy as np
import numpy.typing as npt

from pliant.shared.errors import ProtocolError
from pliant.shared.protocol import masked, rice
from pliant.shared.protocol.codes import ErrorCode

Array = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]

MAX_FIXED = 1 << 24
"""Quantised samples must satisfy |q| < MAX_FIXED."""
MIN_BITS, MAX_BITS = 0, 20


@dataclass(frozen=True)
class UpstreamEncoding:
    """Quantisation steps (2^-bits) and the prediction order of an Upstream batch.

    Defaults: targets 2^-11 (0.49 mrad, max error 0.24 mrad or 0.24 mm), torques
    2^-4 N m (max error 0.031 N m), target velocities 2^-7 rad/s, k_stiff 2^-8.
    """

    target_bits: int = 11
    torque_bits: int = 4
    velocity_bits: int = 7
    stiffness_bits: int = 8
    order: int = 2

    def __post_init__(self) -> None:
        for name in ("target_bits", "torque_bits", "velocity_bits", "stiffness_bits"):
            value = getattr(self, name)
            if type(value) is not int:
                raise ProtocolError(ErrorCode.BAD_TYPE, f"UpstreamEncoding.{name} must be an int")
            if not MIN_BITS <= value <= MAX_BITS:
                raise ProtocolError(
                    ErrorCode.OUT_OF_RANGE,
                    f"UpstreamEncoding.{name}={value} outside {MIN_BITS}..{MAX_BITS}",
                )
        if type(self.order) is not int:
            raise ProtocolError(ErrorCode.BAD_TYPE, "UpstreamEncoding.order must be an int")
        if not 0 <= self.order <= 2:
            raise ProtocolError(
                ErrorCode.OUT_OF_RANGE, f"UpstreamEncoding.order={self.order} not 0..2"
            )

    def as_wire(self) -> list[int]:
        """[order, target_bits, torque_bits, velocity_bits, stiffness_bits]."""
        return [
            self.order,
            self.target_bits,
            self.torque_bits,
            self.velocity_bits,
            self.stiffness_bits,
        ]

    @classmethod
    def from_wire(cls, values: list[int]) -> UpstreamEncoding:
        order, target, torque, velocity, stiffness = values
        return cls(target, torque, velocity, stiffness, order)


def quantise(x: Array, bits: int, field: str) -> IntArray:
    """floor(x * 2^bits + 0.5), checked to lie within +-MAX_FIXED."""
    scaled = np.asarray(x, dtype=np.float64) * float(1 << bits)
    scaled += 0.5
    np.floor(scaled, out=scaled)
    if scaled.size and max(-float(scaled.min()), float(scaled.max())) >= MAX_FIXED:
        limit = MAX_FIXED / float(1 << bits)
        raise ProtocolError(ErrorCode.OUT_OF_RANGE, f"{field}: |value| must be below {limit:g}")
    q: IntArray = scaled.astype(np.int64)
    return q


def _residuals(q: IntArray, order: int) -> IntArray:
    """Row i minus its prediction of order min(i, order) from the rows before it."""
    r = q.copy()
    if order >= 1 and q.shape[0] > 1:
        r[1:] = q[1:] - q[:-1]
    if order >= 2 and q.shape[0] > 2:
        r[2:] = q[2:] - 2 * q[1:-1] + q[:-2]
    return r


def _integrate(r: IntArray, order: int) -> IntArray:
    """Inverse of `_residuals`."""
    if order == 0:
        return r
    q = np.cumsum(r, axis=0)
    if order == 2 and q.shape[0] > 1:
        q[1:] -= q[0]  # the running sums of the first differences
        np.cumsum(q, axis=0, out=q)
    return q


def _groups(n: int, k: int, order: int, history: int) -> list[int]:
    head = max(0, min(n, order - history))
    return [k] * head + [(n - head) * k]


def _history(previous: IntArray | None, order: int, k: int) -> IntArray:
    if previous is None or order == 0:
        return np.zeros((0, k), dtype=np.int64)
    return previous[-order:]


def pack(
    x: Array, bits: int, order: int, field: str, previous: IntArray | None = None
) -> tuple[bytes, IntArray]:
    """Encode x (n, k) with step 2^-bits and time prediction `order`, continuing from the
    quantised rows `previous` (h, k) of the stream if given.

    -> (the block, the last two quantised rows of the stream for the next batch)."""
    return pack_arrays([x], [bits], order, [field], [previous])[0]


def unpack(
    data: bytes,
    n: int,
    k: int,
    bits: int,
    order: int,
    field: str,
    previous: IntArray | None = None,
) -> tuple[Array, IntArray]:
    """Inverse of `pack`: -> ((n, k) float64 values on the 2^-bits grid, the new tail)."""
    return unpack_arrays([data], n, [k], [bits], order, [field], [previous])[0]


@lru_cache(maxsize=64)
def _scales(widths: tuple[int, ...], bits: tuple[int, ...], inverse: bool) -> Array:
    """(K,) 2^bits (or 2^-bits) of each column of arrays side by side (read-only)."""
    out = np.repeat([float(1 << b) for b in bits], widths)
    if inverse:
        out = 1.0 / out
    out.flags.writeable = False
    return out


_A = TypeVar("_A", Array, IntArray)


def _side_by_side(arrays: list[_A]) -> _A:
    return arrays[0] if len(arrays) == 1 else np.concatenate(arrays, axis=1)


def _histories(
    previous: list[IntArray | None], order: int, widths: list[int]
) -> list[IntArray] | None:
    """Each array's history rows (`_history`), or None where their row counts differ (the
    arrays are then coded one by one: side by side needs one history length)."""
    prevs = [_history(p, order, k) for p, k in zip(previous, widths, strict=True)]
    return prevs if all(p.shape[0] == prevs[0].shape[0] for p in prevs) else None


def _columns(widths: list[int], tails: IntArray) -> list[tuple[int, slice, IntArray]]:
    """(width, its columns, its tail rows) of each array side by side in `tails`' columns."""
    out = []
    c = 0
    for k in widths:
        out.append((k, slice(c, c + k), tails[:, c : c + k]))
        c += k
    return out


def pack_arrays(
    xs: list[Array],
    bits: list[int],
    order: int,
    fields: list[str],
    previous: list[IntArray | None],
) -> list[tuple[bytes, IntArray]]:
    """`pack` of several arrays of n rows each, the arithmetic done once on all of them
    side by side (a batch's arrays cost little more than one): the same blocks."""
    xs = [np.asarray(x, dtype=np.float64) for x in xs]
    widths = [x.shape[1] for x in xs]
    prevs = _histories(previous, order, widths)
    if prevs is None or any(x.shape[0] != xs[0].shape[0] for x in xs):
        return [
            pack_arrays([x], [b], order, [f], [p])[0]
            for x, b, f, p in zip(xs, bits, fields, previous, strict=True)
        ]
    n, h = xs[0].shape[0], prevs[0].shape[0]
    scaled = _side_by_side(xs) * _scales(tuple(widths), tuple(bits), False)
    scaled += 0.5
    np.floor(scaled, out=scaled)
    if scaled.size and max(-float(scaled.min()), float(scaled.max())) >= MAX_FIXED:
        for x, b, f in zip(xs, bits, fields, strict=True):
            quantise(x, b, f)  # raises for the first array out of range
    q: IntArray = scaled.astype(np.int64)
    seq = np.concatenate([_side_by_side(prevs), q]) if h else q
    z = rice.zigzag(_residuals(seq, order)[h:])
    return [
        (masked.encode(z[:, cols].ravel(), _groups(n, k, order, h), masked.columns(n, k), k), tail)
        for k, cols, tail in _columns(widths, seq[-2:])
    ]


def unpack_arrays(
    blocks: list[bytes],
    n: int,
    widths: list[int],
    bits: list[int],
    order: int,
    fields: list[str],
    previous: list[IntArray | None],
) -> list[tuple[Array, IntArray]]:
    """`unpack` of several blocks of n rows each, the arithmetic after the Rice blocks done
    once on all of them side by side. The values come back as views of one array."""
    prevs = _histories(previous, order, widths)
    if prevs is None:
        return [
            unpack_arrays([d], n, [k], [b], order, [f], [p])[0]
            for d, k, b, f, p in zip(blocks, widths, bits, fields, previous, strict=True)
        ]
    h = prevs[0].shape[0]
    coded = [
        values.reshape(n, k)
        for values, k in zip(
            masked.decode_columns(
                [
                    (data, _groups(n, k, order, h), n, k, field)
                    for data, k, field in zip(blocks, widths, fields, strict=True)
                ]
            ),
            widths,
            strict=True,
        )
    ]
    r = rice.unzigzag(_side_by_side(coded))
    if h:  # the history's own residuals ahead of the batch's (its rows are in range)
        r = np.concatenate([_residuals(_side_by_side(prevs), order), r])
    seq = _integrate(r, order)
    new = seq[h:]
    if new.size and max(-int(new.min()), int(new.max())) >= MAX_FIXED:
        for (_, cols, _), field in zip(_columns(widths, seq[-2:]), fields, strict=True):
            if int(np.abs(new[:, cols]).max(initial=0)) >= MAX_FIXED:
                raise ProtocolError(
                    ErrorCode.OUT_OF_RANGE, f"{field}: value outside the fixed-point range"
                )
    values = new * _scales(tuple(widths), tuple(bits), True)
    return [(values[:, cols], tail) for _, cols, tail in _columns(widths, seq[-2:])]


class UpstreamHistory:
    """The end of the last batch of one Upstream stream, as both ends hold it: a batch
    that starts right after it, with the same arrays, encoding and widths, is coded
    against it ("delta": true) instead of starting afresh."""

    def __init__(self) -> None:
        self._next_step: int | None = None
        self._encoding: UpstreamEncoding | None = None
        self._tails: dict[str, IntArray] = {}

    def previous(
        self, first_step: int, encoding: UpstreamEncoding, widths: dict[str, int]
    ) -> dict[str, IntArray] | None:
        """The tails a batch starting at `first_step` with arrays of `widths` may use."""
        if first_step != self._next_step or encoding != self._encoding:
            return None
        if {name: t.shape[1] for name, t in self._tails.items()} != widths:
            return None
        return self._tails

    def commit(
        self, next_step: int, encoding: UpstreamEncoding, tails: dict[str, IntArray]
    ) -> None:
        self._next_step = next_step
        self._encoding = encoding
        self._tails = dict(tails)

    def reset(self) -> None:
        self.__init__()  # type: ignore[misc]
