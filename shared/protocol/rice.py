"""Golomb-Rice coding of small non-negative integers, vectorised with numpy.

The values are split into consecutive groups; each group has one Rice parameter m
(0..MAX_PARAM), chosen by the encoder as the smallest m that minimises the group's
bit count. A value v is coded as its quotient q = v >> m in unary (q one-bits, then a
zero-bit) and its remainder, the low m bits of v, most significant bit first.

Layout of an encoded block (see docs/protocol.md, "Rice block"):

    byte 0 .. G-1   the Rice parameter of each group (one byte each; 0 for an empty group)
    then bits       every value's unary quotient, in order, then every value's remainder,
                    in order; packed most significant bit first, the last byte padded
                    with zero-bits (no padding byte when the bit count is a multiple of 8)

Quotients first and remainders after lets the decoder find every value with a few
array operations instead of a loop.

Cost: a block of a few hundred values is dominated by numpy's per-call overhead, not
by its arithmetic (docs/architecture.md, "What the codec pays"), so both directions
work group by group (a block has one to three) with a handful of array calls each,
`decode_many` does several blocks in one pass, and scalars stay Python ints.
`pliant bench codec` measures them; tests/shared/protocol/test_rice.py checks them
against a slow reference of the layout above.
"""

from __future__ import annotations

from collections.abc import Sequence
from functools import lru_cache

import numpy as np
import numpy.typing as npt

from pliant.shared.errors import ProtocolError
from pliant.shared.protocol.codes import ErrorCode

IntArray = npt.NDArray[np.int64]

MAX_PARAM = 26
"""Largest Rice parameter."""
MAX_VALUE = (1 << 27) - 1
"""Largest codable value: quantised samples stay within +-2^24, residuals within 2^26."""


def zigzag(r: IntArray) -> IntArray:
    """Signed -> unsigned: 0, -1, 1, -2, ... -> 0, 1, 2, 3, ... (|r| < 2^62)."""
    r = np.asarray(r, dtype=np.int64)
    z: IntArray = (r << 1) ^ (r >> 63)
    return z


def unzigzag(z: IntArray) -> IntArray:
    z = np.asarray(z, dtype=np.int64)
    r: IntArray = (z >> 1) ^ -(z & 1)
    return r


def _plan(values: IntArray) -> tuple[int, int]:
    """(the smallest m that minimises the Rice-coded size of `values` (>= 0), that size
    in bits).

    The size f(m) = sum(v >> m) + N (1 + m) is convex in m: f(m+1) - f(m) =
    N - sum(ceil((v >> m) / 2)) never decreases. The smallest minimiser is the first m
    whose difference is >= 0; the walk starts near log2 of the mean, so it takes a few
    sums whatever the values' magnitude."""
    n = values.size
    if n == 0:
        return 0, 0
    total = int(values.sum())
    m = min(max((total // n).bit_length() - 1, 0), MAX_PARAM)
    # sum(v >> j) for j = m-2 .. m+1 in one call (the minimiser is about log2 of the
    # mean less a half): the walk rarely leaves them
    lo = max(m - 2, 0)
    window = _window(lo)
    sums: dict[int, int] = {0: total}
    sums.update(zip(window.tolist(), (values[:, None] >> window).sum(axis=0).tolist(), strict=True))

    def s(j: int) -> int:  # sum(v >> j), each at most once
        if j not in sums:
            sums[j] = int((values >> j).sum())
        return sums[j]

    if m < MAX_PARAM and n - s(m) + s(m + 1) < 0:  # still falling: walk up
        m += 1
        while m < MAX_PARAM and n - s(m) + s(m + 1) < 0:
            m += 1
    else:  # f(m+1) >= f(m): walk down while the step before does not fall either
        while m > 0 and n - s(m - 1) + s(m) >= 0:
            m -= 1
    return m, s(m) + n * (1 + m)


def best_param(values: IntArray) -> int:
    """The smallest m that minimises the Rice-coded size of `values` (>= 0)."""
    return _plan(np.asarray(values, dtype=np.int64).ravel())[0]


def check_values(v: IntArray) -> None:
    if v.size and (int(v.min()) < 0 or int(v.max()) > MAX_VALUE):
        raise ProtocolError(ErrorCode.OUT_OF_RANGE, f"residual outside 0..{MAX_VALUE}")


def plan(v: IntArray, sizes: Sequence[int]) -> tuple[list[int], int]:
    """(each group's parameter, the block's length in bytes) of checked values `v`."""
    params, nbits, start = [], 0, 0
    for size in sizes:
        m, bits = _plan(v[start : start + size])
        params.append(m)
        nbits += bits
        start += size
    return params, len(sizes) + (nbits + 7) // 8


def write(v: IntArray, sizes: Sequence[int], params: Sequence[int]) -> bytes:
    """The block of checked values `v` in groups of `sizes` with parameters `params`."""
    if not v.size:
        return bytes(params)
    if len(sizes) == 1:
        m: IntArray | int = params[0]
    else:
        m = np.repeat(np.asarray(params, dtype=np.int64), sizes)
    q = v >> m
    # Unary part: q ones then a zero per value.
    ends = np.cumsum(q + 1)
    unary = np.ones(int(ends[-1]), dtype=np.uint8)
    unary[ends - 1] = 0
    parts = [unary]
    # Remainder part: m bits per value, most significant first, group by group.
    start = 0
    for size, p in zip(sizes, params, strict=True):
        if p and size:
            r = v[start : start + size]
            parts.append(((r[:, None] >> _shifts(p)) & 1).astype(np.uint8).ravel())
        start += size
    bits = parts[0] if len(parts) == 1 else np.concatenate(parts)
    return bytes(params) + np.packbits(bits).tobytes()


def encode(values: IntArray, sizes: Sequence[int]) -> bytes:
    """Rice-code `values` (N,), all in 0..MAX_VALUE, split in groups of `sizes` (sum N)."""
    v = np.asarray(values, dtype=np.int64).ravel()
    if sum(sizes) != v.size:
        raise ValueError(f"group sizes {list(sizes)} do not add up to {v.size} values")
    check_values(v)
    return write(v, sizes, plan(v, sizes)[0])


@lru_cache(maxsize=MAX_PARAM + 1)
def _window(lo: int) -> IntArray:
    """lo .. lo+3, the shifts `_plan` sums at once (read-only)."""
    out = np.arange(lo, lo + 4, dtype=np.int64)
    out.flags.writeable = False
    return out


@lru_cache(maxsize=MAX_PARAM + 1)
def _shifts(m: int) -> IntArray:
    """m-1, ..., 1, 0: the shifts of an m-bit remainder's bits, most significant first."""
    out = np.arange(m - 1, -1, -1, dtype=np.int64)
    out.flags.writeable = False
    return out


@lru_cache(maxsize=MAX_PARAM + 1)
def _weights(m: int) -> IntArray:
    """2^(m-1), ..., 2, 1: the weights of an m-bit remainder's bits."""
    out = np.int64(1) << _shifts(m)
    out.flags.writeable = False
    return out


def decode(data: bytes, sizes: Sequence[int], field: str) -> IntArray:
    """Inverse of `encode`; `field` names the data in error messages.

    Raises ProtocolError(ErrorCode.MALFORMED) for a truncated, padded or over-long block and
    ProtocolError(ErrorCode.OUT_OF_RANGE) for a value above MAX_VALUE.
    """
    groups = len(sizes)
    n = sum(sizes)
    if len(data) < groups:
        raise ProtocolError(ErrorCode.MALFORMED, f"{field}: truncated Rice block")
    params = list(data[:groups])
    if params and max(params) > MAX_PARAM:
        raise ProtocolError(ErrorCode.MALFORMED, f"{field}: Rice parameter above {MAX_PARAM}")
    for p, size in zip(params, sizes, strict=True):
        if size == 0 and p != 0:
            raise ProtocolError(
                ErrorCode.MALFORMED, f"{field}: parameter of an empty group is not 0"
            )
    body = data[groups:]
    if n == 0:
        if body:
            raise ProtocolError(ErrorCode.MALFORMED, f"{field}: data after an empty Rice block")
        return np.zeros(0, dtype=np.int64)
    bits = np.unpackbits(np.frombuffer(body, dtype=np.uint8))
    zeros = np.flatnonzero(bits == 0)
    if zeros.size < n:
        raise ProtocolError(ErrorCode.MALFORMED, f"{field}: truncated Rice block")
    ends = zeros[:n]
    start = int(ends[-1]) + 1
    total = start + sum(p * size for p, size in zip(params, sizes, strict=True))
    if total > bits.size:
        raise ProtocolError(ErrorCode.MALFORMED, f"{field}: truncated Rice block")
    pad = bits.size - total
    if pad >= 8 or (pad and body[-1] & ((1 << pad) - 1)):
        raise ProtocolError(ErrorCode.MALFORMED, f"{field}: bad padding after the Rice block")
    # Quotients: the run of ones before each value's zero.
    q = ends.astype(np.int64)
    q[1:] -= ends[:-1]
    q -= 1
    q[0] += 1
    if q.size and int(q.max()) > MAX_VALUE:  # before a shift could overflow
        raise ProtocolError(ErrorCode.OUT_OF_RANGE, f"{field}: residual above {MAX_VALUE}")
    # Remainders: group by group, an (size, m) matrix of bits times their weights.
    values: IntArray = q
    a = 0
    for p, size in zip(params, sizes, strict=True):
        if p:
            seg = bits[start : start + p * size].reshape(size, p)
            values[a : a + size] <<= p
            values[a : a + size] |= seg @ _weights(p)
            start += p * size
        a += size
    if int(values.max()) > MAX_VALUE:
        raise ProtocolError(ErrorCode.OUT_OF_RANGE, f"{field}: residual above {MAX_VALUE}")
    return values


def decode_many(blocks: Sequence[tuple[bytes, Sequence[int], str]]) -> list[IntArray]:
    """`decode` of several blocks (data, sizes, field) in one pass over their bits
    together: a few array calls for all of them instead of a dozen each. A block the
    pass finds wrong is decoded again alone, in order, for `decode`'s own error."""
    out = _decode_together(blocks)
    if out is None:
        for data, sizes, field in blocks:
            decode(data, sizes, field)  # raises for the first wrong block
        raise AssertionError("a Rice block failed together but decodes alone")  # pragma: no cover
    return out


@lru_cache(maxsize=1024)
def _layout(key: tuple[tuple[int, int], ...]) -> tuple[IntArray, IntArray, IntArray, IntArray]:
    """For groups (param, size) side by side: each value's param, the weight of each
    remainder bit, the first remainder bit of each value that has one, and the index of
    those values (all read-only)."""
    params = np.repeat([p for p, _ in key], [s for _, s in key]).astype(np.int64)
    coded = [(p, s) for p, s in key if p and s]
    empty = np.zeros(0, dtype=np.int64)
    weights = np.concatenate([np.tile(_weights(p), s) for p, s in coded] or [empty])
    starts = np.cumsum(np.concatenate([[0], params[params > 0]]))[:-1]
    which = np.flatnonzero(params > 0)
    out = (params, weights.astype(np.int64), starts.astype(np.int64), which)
    for a in out:
        a.flags.writeable = False
    return out


def _decode_together(blocks: Sequence[tuple[bytes, Sequence[int], str]]) -> list[IntArray] | None:
    """The values of every block, or None if any block is wrong."""
    bodies, counts, bit_starts, key = [], [], [], []
    bit = 0
    for data, sizes, _ in blocks:
        groups = len(sizes)
        if len(data) < groups:
            return None
        params = data[:groups]
        for p, size in zip(params, sizes, strict=True):
            if p > MAX_PARAM or (size == 0 and p):
                return None
            key.append((p, size))
        body = data[groups:]
        n = sum(sizes)
        if n == 0 and body:
            return None
        bodies.append(body)
        counts.append(n)
        bit_starts.append(bit)
        bit += 8 * len(body)
    total_n = sum(counts)
    if total_n == 0:
        return [np.zeros(0, dtype=np.int64) for _ in blocks]
    bits = np.unpackbits(np.frombuffer(b"".join(bodies), dtype=np.uint8))
    zeros = np.flatnonzero(bits == 0)
    live = [j for j, n in enumerate(counts) if n]
    live_counts = [counts[j] for j in live]
    heads = [0]
    for n in live_counts[:-1]:
        heads.append(heads[-1] + n)
    first = np.searchsorted(zeros, [bit_starts[j] for j in live]).tolist()
    last = [f + n - 1 for f, n in zip(first, live_counts, strict=True)]
    if max(last) >= zeros.size:
        return None
    last_zero = dict(zip(live, zeros[last].tolist(), strict=True))
    # the quotients: the run of ones before each value's zero, each block from its start
    sel = np.repeat(np.subtract(first, heads), live_counts)
    sel += _arange(total_n)
    ends = zeros[sel]
    before = np.empty_like(ends)
    before[1:] = ends[:-1]
    before[heads] = [bit_starts[j] - 1 for j in live]
    q = ends - before
    q -= 1
    # the remainders: every block's bits after its last zero, found by one gather
    regions, region_sizes = [], []
    for j, (data, sizes, _) in enumerate(blocks):
        end = bit_starts[j] + 8 * len(bodies[j])
        start = last_zero[j] + 1 if counts[j] else end
        if start > end:
            return None
        for p, size in zip(data[: len(sizes)], sizes, strict=True):
            if p and size:
                regions.append(start)
                region_sizes.append(p * size)
            start += p * size
        pad = end - start
        if pad < 0 or pad >= 8 or (pad and bodies[j][-1] & ((1 << pad) - 1)):
            return None
    m, weights, value_starts, which = _layout(tuple(key))
    values: IntArray = q << m
    if regions:
        offsets = [0]
        for size in region_sizes[:-1]:
            offsets.append(offsets[-1] + size)
        idx = np.repeat(np.subtract(regions, offsets), region_sizes)
        idx += _arange(int(weights.size))
        rem = np.add.reduceat(bits[idx] * weights, value_starts)
        values[which] |= rem
    if int(values.max()) > MAX_VALUE:
        return None
    out, a = [], 0
    for n in counts:
        out.append(values[a : a + n])
        a += n
    return out


@lru_cache(maxsize=64)
def _arange(n: int) -> IntArray:
    out = np.arange(n, dtype=np.int64)
    out.flags.writeable = False
    return out
