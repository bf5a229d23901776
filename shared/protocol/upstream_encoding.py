"""The compact encoding of an Upstream batch's arrays: fixed point, predicted along time,
Rice-coded.

Each array (n, k) of a batch (n records of k values) is coded on its own:

1. Fixed point: q = floor(x * 2^bits + 0.5), an integer with |q| < 2^24. The step is
   2^-bits (rad or m for targets, N m for torques, rad/s or m/s for velocities); the
   reconstruction error is at most half a step. Since protocol version 3 `bits` may be
   set per column (the array's bits plus a column's offset, -8..20): a client gives every
   column the step that has the same effect on the motion (`column_offsets`).
2. Prediction along time, per column, of order p (0, 1 or 2; one order per array since
   version 3): row i is predicted from rows i-1 and i-2 with order min(i, p):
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
saves the costly absolute row (about a third of the bytes at 10 records per batch), and
it carries no `encoding`: it has the one of the batch it continues.
"""

from __future__ import annotations

import math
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
"""An array's own fractional bits (`UpstreamEncoding.target_bits` ...)."""
COLUMN_MIN_BITS = -8
"""A column's bits (the array's plus the column's offset) lie in COLUMN_MIN_BITS..MAX_BITS:
steps from 2^-20 to 2^8 (256 N for a root force)."""
ARRAYS = ("targets", "k_stiff", "torques", "target_velocities")
"""The arrays of a batch, in wire order."""

Bits = int | tuple[int, ...]
"""An array's fractional bits: one for all its columns, or one per column."""


def _check_int(value: object, name: str, lo: int, hi: int) -> int:
    if type(value) is not int:
        raise ProtocolError(ErrorCode.BAD_TYPE, f"UpstreamEncoding.{name} must be an int")
    if not lo <= value <= hi:
        raise ProtocolError(
            ErrorCode.OUT_OF_RANGE, f"UpstreamEncoding.{name}={value} outside {lo}..{hi}"
        )
    return value


@dataclass(frozen=True)
class UpstreamEncoding:
    """Quantisation steps (2^-bits) and the prediction orders of an Upstream batch.

    Defaults: targets 2^-11 (0.49 mrad, max error 0.24 mrad or 0.24 mm), torques
    2^-4 N m (max error 0.031 N m), target velocities 2^-7 rad/s, k_stiff 2^-8, every
    array predicted with order 2.

    Since protocol version 3: `torque_order` and `velocity_order` (None: `order`) predict
    the torques and the target velocities with their own order (coarse steps dither, and
    a dithering column costs less as first differences), and `target_offsets`,
    `torque_offsets`, `velocity_offsets` (one int per column, or () for none) add to the
    array's bits column by column, so that each column gets its own step 2^-(bits +
    offset) (`column_offsets` makes them from the avatar's gains).
    """

    target_bits: int = 11
    torque_bits: int = 4
    velocity_bits: int = 7
    stiffness_bits: int = 8
    order: int = 2
    torque_order: int | None = None
    velocity_order: int | None = None
    target_offsets: tuple[int, ...] = ()
    torque_offsets: tuple[int, ...] = ()
    velocity_offsets: tuple[int, ...] = ()

    def __post_init__(self) -> None:
        for name in ("target_bits", "torque_bits", "velocity_bits", "stiffness_bits"):
            _check_int(getattr(self, name), name, MIN_BITS, MAX_BITS)
        _check_int(self.order, "order", 0, 2)
        for name in ("torque_order", "velocity_order"):
            if getattr(self, name) is None:
                object.__setattr__(self, name, self.order)
            _check_int(getattr(self, name), name, 0, 2)
        for name, base in (
            ("target_offsets", self.target_bits),
            ("torque_offsets", self.torque_bits),
            ("velocity_offsets", self.velocity_bits),
        ):
            offsets = getattr(self, name)
            if not isinstance(offsets, tuple):
                raise ProtocolError(
                    ErrorCode.BAD_TYPE, f"UpstreamEncoding.{name} must be a tuple of ints"
                )
            if len(offsets) > 256:
                raise ProtocolError(ErrorCode.TOO_LARGE, f"UpstreamEncoding.{name}: > 256")
            for o in offsets:
                _check_int(o, name, COLUMN_MIN_BITS - base, MAX_BITS - base)

    def orders(self) -> tuple[int, int, int, int]:
        """The prediction order of each array of `ARRAYS`."""
        t, v = self.torque_order, self.velocity_order
        assert t is not None and v is not None  # set in __post_init__
        return (self.order, self.order, t, v)

    def bits(self, array: str) -> Bits:
        """The fractional bits of `array` (one of `ARRAYS`): an int, or one per column."""
        base, offsets = {
            "targets": (self.target_bits, self.target_offsets),
            "k_stiff": (self.stiffness_bits, ()),
            "torques": (self.torque_bits, self.torque_offsets),
            "target_velocities": (self.velocity_bits, self.velocity_offsets),
        }[array]
        return tuple(base + o for o in offsets) if offsets else base

    def check_widths(self, nq: int, nv: int, velocities: bool) -> None:
        """Offsets, where given, must have one value per column of their array."""
        for name, offsets, k, present in (
            ("target_offsets", self.target_offsets, nq, True),
            ("torque_offsets", self.torque_offsets, nv, nv > 0),
            ("velocity_offsets", self.velocity_offsets, nq, velocities),
        ):
            if offsets and (not present or len(offsets) != k):
                raise ProtocolError(
                    ErrorCode.BAD_SHAPE,
                    f"UpstreamEncoding.{name} has {len(offsets)} values for "
                    f"{k if present else 'no'} columns",
                )

    def as_wire(self) -> list[int]:
        """[order, target_bits, torque_bits, velocity_bits, stiffness_bits], then
        [torque_order, velocity_order] when either differs from `order`."""
        out = [
            self.order,
            self.target_bits,
            self.torque_bits,
            self.velocity_bits,
            self.stiffness_bits,
        ]
        if (self.torque_order, self.velocity_order) != (self.order, self.order):
            out += [int(self.torque_order or 0), int(self.velocity_order or 0)]
        return out

    def offsets_wire(self) -> list[bytes] | None:
        """The offsets as three int8 byte strings (targets, torques, velocities), or None
        when there are none."""
        parts = (self.target_offsets, self.torque_offsets, self.velocity_offsets)
        if not any(parts):
            return None
        return [np.asarray(p, dtype=np.int8).tobytes() for p in parts]

    @classmethod
    def from_wire(cls, values: list[int], offsets: list[bytes] | None = None) -> UpstreamEncoding:
        if len(values) == 5:
            order, target, torque, velocity, stiffness = values
            t_order = v_order = order
        else:
            order, target, torque, velocity, stiffness, t_order, v_order = values
        t_off, q_off, v_off = offsets if offsets is not None else (b"", b"", b"")
        return cls(
            target,
            torque,
            velocity,
            stiffness,
            order,
            t_order,
            v_order,
            *(tuple(np.frombuffer(o, dtype=np.int8).tolist()) for o in (t_off, q_off, v_off)),
        )


def column_offsets(gains: Array, unit: float, lo: int, hi: int) -> tuple[int, ...]:
    """One offset per column that gives column i the step 2^-(bits + offset_i) closest to
    gains[i] / unit times the array's step 2^-bits, a power of two (both ends then agree
    bit for bit), offsets within lo..hi: -> round(log2(unit / gains[i])).

    For the torques with the main servos' damping gains kv (from the Welcome) a torque
    step then moves each joint by about the same velocity error (step / kv): the root's
    forces (kv = 5000 N s/m) get 2^8 times the step of a finger (kv ~ 0.1)."""
    g = np.asarray(gains, dtype=np.float64)
    if g.size == 0 or not np.all(np.isfinite(g)) or float(g.min()) <= 0.0:
        raise ProtocolError(ErrorCode.OUT_OF_RANGE, "column_offsets: gains must be > 0")
    out = np.floor(np.log2(unit / g) + 0.5)
    return tuple(int(o) for o in np.clip(out, lo, hi))


def _scale(bits: Bits) -> float | Array:
    """2^bits of one array: a float, or (k,) per column."""
    if isinstance(bits, int):
        return math.ldexp(1.0, bits)
    return np.ldexp(1.0, np.asarray(bits, dtype=np.int64))


def quantise(x: Array, bits: Bits, field: str) -> IntArray:
    """floor(x * 2^bits + 0.5), checked to lie within +-MAX_FIXED; `bits` one for every
    value or one per column (the last axis)."""
    scaled = np.asarray(x, dtype=np.float64) * _scale(bits)
    scaled += 0.5
    np.floor(scaled, out=scaled)
    if scaled.size and max(-float(scaled.min()), float(scaled.max())) >= MAX_FIXED:
        top = max(bits) if isinstance(bits, tuple) else bits
        limit = MAX_FIXED / math.ldexp(1.0, top)
        raise ProtocolError(
            ErrorCode.OUT_OF_RANGE, f"{field}: |value| must be below {limit:g} (its step)"
        )
    q: IntArray = scaled.astype(np.int64)
    return q


def _residuals(q: IntArray, order: int | IntArray) -> IntArray:
    """Row i minus its prediction of order min(i, order) from the rows before it; `order`
    one for all columns or (k,) one per column."""
    r = q.copy()
    o = np.asarray(order)
    if q.shape[0] > 1 and np.any(o >= 1):
        d1 = q[1:] - q[:-1]
        r[1:] = np.where(o >= 1, d1, q[1:])
        if q.shape[0] > 2 and np.any(o >= 2):
            r[2:] = np.where(o >= 2, d1[1:] - d1[:-1], r[2:])
    return r


def _integrate(r: IntArray, order: int | IntArray) -> IntArray:
    """Inverse of `_residuals`."""
    o = np.asarray(order)
    if not np.any(o >= 1):
        return r
    s1 = np.cumsum(r, axis=0)  # order 1
    if np.any(o >= 2) and r.shape[0] > 1:
        d = s1.copy()
        d[1:] -= s1[0]  # the running sums of the first differences
        s2 = np.cumsum(d, axis=0)
    else:
        s2 = s1
    out: IntArray = np.where(o >= 2, s2, np.where(o >= 1, s1, r))
    return out


def _groups(n: int, k: int, order: int, history: int) -> list[int]:
    head = max(0, min(n, order - history))
    return [k] * head + [(n - head) * k]


def _history(previous: IntArray | None, order: int, k: int) -> IntArray:
    """The last `order` rows of the stream before the batch (none for a key batch)."""
    if previous is None or order == 0:
        return np.zeros((0, k), dtype=np.int64)
    return previous[-order:]


def pack(
    x: Array,
    bits: Bits,
    order: int,
    field: str,
    previous: IntArray | None = None,
) -> tuple[bytes, IntArray]:
    """Encode x (n, k) with step 2^-bits (or per column) and time prediction `order`,
    continuing from the quantised rows `previous` (h, k) of the stream if given.

    -> (the block, the last two quantised rows of the stream for the next batch)."""
    return pack_arrays([x], [bits], [order], [field], [previous])[0]


def unpack(
    data: bytes,
    n: int,
    k: int,
    bits: Bits,
    order: int,
    field: str,
    previous: IntArray | None = None,
) -> tuple[Array, IntArray]:
    """Inverse of `pack`: -> ((n, k) float64 values on the 2^-bits grid, the new tail)."""
    return unpack_arrays([data], n, [k], [bits], [order], [field], [previous])[0]


@lru_cache(maxsize=64)
def _scales(widths: tuple[int, ...], bits: tuple[Bits, ...], inverse: bool) -> Array:
    """(K,) 2^bits (or 2^-bits) of each column of arrays side by side (read-only)."""
    per_column = [
        np.full(k, float(b)) if isinstance(b, int) else np.asarray(b, dtype=np.float64)
        for k, b in zip(widths, bits, strict=True)
    ]
    exponents = np.concatenate(per_column) if per_column else np.zeros(0)
    out: Array = np.ldexp(1.0, (-exponents if inverse else exponents).astype(np.int64))
    out.flags.writeable = False
    return out


@lru_cache(maxsize=64)
def _column_orders(widths: tuple[int, ...], orders: tuple[int, ...]) -> IntArray:
    out: IntArray = np.repeat(np.asarray(orders, dtype=np.int64), widths)
    out.flags.writeable = False
    return out


_A = TypeVar("_A", Array, IntArray)


def _side_by_side(arrays: list[_A]) -> _A:
    return arrays[0] if len(arrays) == 1 else np.concatenate(arrays, axis=1)


def _histories(
    previous: list[IntArray | None], orders: list[int], widths: list[int]
) -> list[IntArray] | None:
    """Each array's history rows (the last max(orders) rows of its tail), or None where
    their row counts differ (the arrays are then coded one by one: side by side needs one
    history length). An array of a lower order ignores the rows it does not need."""
    top = max(1, *orders)  # at least the row that a one-row batch's tail keeps
    prevs = [_history(p, top, k) for p, k in zip(previous, widths, strict=True)]
    return prevs if all(p.shape[0] == prevs[0].shape[0] for p in prevs) else None


def _columns(widths: list[int], tails: IntArray) -> list[tuple[int, slice, IntArray]]:
    """(width, its columns, its tail rows) of each array side by side in `tails`' columns."""
    out = []
    c = 0
    for k in widths:
        out.append((k, slice(c, c + k), tails[:, c : c + k]))
        c += k
    return out


def _check_bits(bits: Bits, k: int, field: str) -> None:
    if isinstance(bits, tuple) and len(bits) != k:
        raise ProtocolError(ErrorCode.BAD_SHAPE, f"{field}: {len(bits)} steps for {k} columns")


def pack_arrays(
    xs: list[Array],
    bits: list[Bits],
    orders: list[int],
    fields: list[str],
    previous: list[IntArray | None],
) -> list[tuple[bytes, IntArray]]:
    """`pack` of several arrays of n rows each, the arithmetic done once on all of them
    side by side (a batch's arrays cost little more than one): the same blocks."""
    xs = [np.asarray(x, dtype=np.float64) for x in xs]
    widths = [x.shape[1] for x in xs]
    for b, k, f in zip(bits, widths, fields, strict=True):
        _check_bits(b, k, f)
    prevs = _histories(previous, orders, widths)
    if prevs is None or any(x.shape[0] != xs[0].shape[0] for x in xs):
        return [
            pack_arrays([x], [b], [o], [f], [p])[0]
            for x, b, o, f, p in zip(xs, bits, orders, fields, previous, strict=True)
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
    z = rice.zigzag(_residuals(seq, _column_orders(tuple(widths), tuple(orders)))[h:])
    return [
        (masked.encode(z[:, cols].ravel(), _groups(n, k, o, h), masked.columns(n, k), k), tail)
        for (k, cols, tail), o in zip(_columns(widths, seq[-2:]), orders, strict=True)
    ]


def unpack_arrays(
    blocks: list[bytes],
    n: int,
    widths: list[int],
    bits: list[Bits],
    orders: list[int],
    fields: list[str],
    previous: list[IntArray | None],
) -> list[tuple[Array, IntArray]]:
    """`unpack` of several blocks of n rows each, the arithmetic after the Rice blocks done
    once on all of them side by side. The values come back as views of one array."""
    for b, k, f in zip(bits, widths, fields, strict=True):
        _check_bits(b, k, f)
    prevs = _histories(previous, orders, widths)
    if prevs is None:
        return [
            unpack_arrays([d], n, [k], [b], [o], [f], [p])[0]
            for d, k, b, o, f, p in zip(blocks, widths, bits, orders, fields, previous, strict=True)
        ]
    h = prevs[0].shape[0]
    coded = [
        values.reshape(n, k)
        for values, k in zip(
            masked.decode_columns(
                [
                    (data, _groups(n, k, o, h), n, k, field)
                    for data, k, o, field in zip(blocks, widths, orders, fields, strict=True)
                ]
            ),
            widths,
            strict=True,
        )
    ]
    col_orders = _column_orders(tuple(widths), tuple(orders))
    r = rice.unzigzag(_side_by_side(coded))
    if h:  # the history's own residuals ahead of the batch's (its rows are in range)
        r = np.concatenate([_residuals(_side_by_side(prevs), col_orders), r])
    seq = _integrate(r, col_orders)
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

    @property
    def encoding(self) -> UpstreamEncoding | None:
        """The encoding of the stream so far (a delta batch's, which it does not carry)."""
        return self._encoding

    def commit(
        self, next_step: int, encoding: UpstreamEncoding, tails: dict[str, IntArray]
    ) -> None:
        self._next_step = next_step
        self._encoding = encoding
        self._tails = dict(tails)

    def reset(self) -> None:
        self.__init__()  # type: ignore[misc]
