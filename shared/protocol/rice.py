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
"""

from __future__ import annotations

from collections.abc import Sequence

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
    """Signed -> unsigned: 0, -1, 1, -2, ... -> 0, 1, 2, 3, ..."""
    z: IntArray = np.where(r >= 0, 2 * r, -2 * r - 1).astype(np.int64)
    return z


def unzigzag(z: IntArray) -> IntArray:
    r: IntArray = np.where(z % 2 == 0, z // 2, -(z + 1) // 2).astype(np.int64)
    return r


def best_param(values: IntArray) -> int:
    """The smallest m that minimises the Rice-coded size of `values` (>= 0)."""
    if values.size == 0:
        return 0
    ms = np.arange(MAX_PARAM + 1, dtype=np.int64)
    bits = (values[:, None] >> ms[None, :]).sum(axis=0) + values.size * (1 + ms)
    return int(np.argmin(bits))


def encode(values: IntArray, sizes: Sequence[int]) -> bytes:
    """Rice-code `values` (N,), all in 0..MAX_VALUE, split in groups of `sizes` (sum N)."""
    v = np.asarray(values, dtype=np.int64).ravel()
    if sum(sizes) != v.size:
        raise ValueError(f"group sizes {list(sizes)} do not add up to {v.size} values")
    if v.size and (int(v.min()) < 0 or int(v.max()) > MAX_VALUE):
        raise ProtocolError(ErrorCode.OUT_OF_RANGE, f"residual outside 0..{MAX_VALUE}")
    params = []
    start = 0
    for size in sizes:
        params.append(best_param(v[start : start + size]))
        start += size
    m = np.repeat(np.array(params, dtype=np.int64), np.asarray(sizes, dtype=np.int64))
    q = v >> m
    r = v & ((np.int64(1) << m) - 1)
    # Unary part: q ones then a zero per value.
    unary = np.ones(int(q.sum()) + v.size, dtype=np.uint8)
    unary[np.cumsum(q + 1) - 1] = 0
    # Remainder part: m bits per value, most significant first.
    width = int(m.max()) if v.size else 0
    j = np.arange(width, dtype=np.int64)
    shift = m[:, None] - 1 - j[None, :]
    mask = shift >= 0
    rbits = ((r[:, None] >> np.maximum(shift, 0)) & 1).astype(np.uint8)[mask]
    bits = np.concatenate([unary, rbits])
    return bytes(params) + np.packbits(bits).tobytes()


def decode(data: bytes, sizes: Sequence[int], field: str) -> IntArray:
    """Inverse of `encode`; `field` names the data in error messages.

    Raises ProtocolError(ErrorCode.MALFORMED) for a truncated, padded or over-long block and
    ProtocolError(ErrorCode.OUT_OF_RANGE) for a value above MAX_VALUE.
    """
    groups = len(sizes)
    n = sum(sizes)
    if len(data) < groups:
        raise ProtocolError(ErrorCode.MALFORMED, f"{field}: truncated Rice block")
    params = np.frombuffer(data[:groups], dtype=np.uint8).astype(np.int64)
    if params.size and int(params.max()) > MAX_PARAM:
        raise ProtocolError(ErrorCode.MALFORMED, f"{field}: Rice parameter above {MAX_PARAM}")
    for p, size in zip(params, sizes, strict=True):
        if size == 0 and p != 0:
            raise ProtocolError(
                ErrorCode.MALFORMED, f"{field}: parameter of an empty group is not 0"
            )
    bits = np.unpackbits(np.frombuffer(data[groups:], dtype=np.uint8))
    if n == 0:
        if bits.size:
            raise ProtocolError(ErrorCode.MALFORMED, f"{field}: data after an empty Rice block")
        return np.zeros(0, dtype=np.int64)
    zeros = np.flatnonzero(bits == 0)
    if zeros.size < n:
        raise ProtocolError(ErrorCode.MALFORMED, f"{field}: truncated Rice block")
    ends = zeros[:n].astype(np.int64)
    q = np.diff(ends, prepend=np.int64(-1)) - 1
    m = np.repeat(params, np.asarray(sizes, dtype=np.int64))
    start = int(ends[-1]) + 1
    total = start + int(m.sum())
    if total > bits.size:
        raise ProtocolError(ErrorCode.MALFORMED, f"{field}: truncated Rice block")
    if bits.size - total >= 8 or bits[total:].any():
        raise ProtocolError(ErrorCode.MALFORMED, f"{field}: bad padding after the Rice block")
    offsets = start + np.cumsum(m) - m
    width = int(m.max())
    j = np.arange(width, dtype=np.int64)
    shift = m[:, None] - 1 - j[None, :]
    mask = shift >= 0
    idx = np.where(mask, offsets[:, None] + j[None, :], 0)
    rbits = bits[idx].astype(np.int64) * mask
    r = (rbits << np.maximum(shift, 0)).sum(axis=1) if width else np.zeros(n, dtype=np.int64)
    if int(q.max()) > MAX_VALUE:
        raise ProtocolError(ErrorCode.OUT_OF_RANGE, f"{field}: residual above {MAX_VALUE}")
    values: IntArray = (q << m) | r
    if int(values.max()) > MAX_VALUE:
        raise ProtocolError(ErrorCode.OUT_OF_RANGE, f"{field}: residual above {MAX_VALUE}")
    return values
