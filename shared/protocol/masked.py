"""Rice blocks that leave out what did not change: a mask of the units (columns of an
Upstream array, bodies of a Snapshot avatar) whose residuals are all zero.

Most of a stream's residuals are exactly zero: the joints a performer does not move, an
avatar's resting bodies, a thin client's torques. A plain Rice block still spends one
bit on each. A masked block spends one bit on each unit instead, then codes only the
values of the units that hold a non-zero one (docs/protocol.md, section 4.1):

    byte 0            0xFF, the marker (a plain block starts with a parameter 0..26)
    bytes 1 .. M      the mask: bit u (most significant first) set when unit u holds a
                      non-zero value; M = ceil(units / 8), the padding bits zero
    then              a plain Rice block of the set units' values, in their order, each
                      group keeping those of its own values

The encoder writes whichever of the two forms is shorter (the plain one on a tie), so
that both implementations write the same bytes; a decoder accepts either.
"""

from __future__ import annotations

from collections.abc import Sequence
from functools import lru_cache

import numpy as np
import numpy.typing as npt

from pliant.shared.errors import ProtocolError
from pliant.shared.protocol import rice
from pliant.shared.protocol.codes import ErrorCode

IntArray = npt.NDArray[np.int64]

MARKER = 0xFF
"""First byte of a masked block (never a Rice parameter)."""


@lru_cache(maxsize=256)
def _ends(sizes: tuple[int, ...]) -> tuple[IntArray, tuple[bool, ...]]:
    """The index of each group's last value (0 for a group that ends before the first
    value), and whether the group ends after the first value (read-only)."""
    bounds = np.cumsum(np.asarray(sizes, dtype=np.int64))
    last = np.maximum(bounds - 1, 0)
    last.flags.writeable = False
    return last, tuple(bool(b) for b in bounds)


def _kept_sizes(keep: npt.NDArray[np.bool_], sizes: Sequence[int]) -> list[int]:
    """How many of each group's values `keep` keeps."""
    if len(sizes) == 1:
        return [int(np.count_nonzero(keep))]
    last, past_first = _ends(tuple(sizes))
    counts = np.cumsum(keep)[last].tolist() if keep.size else [0] * len(sizes)
    ends = [c if p else 0 for c, p in zip(counts, past_first, strict=True)]
    return [b - a for a, b in zip([0, *ends[:-1]], ends, strict=True)]


def encode(values: IntArray, sizes: Sequence[int], units: IntArray, n_units: int) -> bytes:
    """values (N,) >= 0 in groups of `sizes`; units (N,) the unit (0..n_units-1) of each."""
    v = np.asarray(values, dtype=np.int64).ravel()
    if sum(sizes) != v.size:
        raise ValueError(f"group sizes {list(sizes)} do not add up to {v.size} values")
    rice.check_values(v)
    used = np.zeros(n_units, dtype=bool)
    used[units[v != 0]] = True
    if used.all():  # nothing to leave out: the masked form is the plain one and a mask
        return rice.write(v, sizes, rice.plan(v, sizes)[0])
    keep = used[units]
    kept = v[keep]
    kept_sizes = _kept_sizes(keep, sizes)
    kept_params, kept_length = rice.plan(kept, kept_sizes)
    # Each value left out costs the plain form at least a bit more than the kept ones
    # cost in theirs: with 8 (mask + 2) of them the masked form is shorter for sure.
    mask_bytes = 1 + (n_units + 7) // 8
    if v.size - kept.size < 8 * (mask_bytes + 1):
        params, length = rice.plan(v, sizes)
        if mask_bytes + kept_length >= length:  # the plain form on a tie
            return rice.write(v, sizes, params)
    head = bytes([MARKER]) + np.packbits(used).tobytes()
    return head + rice.write(kept, kept_sizes, kept_params)


def decode(
    data: bytes, sizes: Sequence[int], units: IntArray, n_units: int, field: str
) -> IntArray:
    """Inverse of `encode`: the N values, plain or masked block alike."""
    if not data or data[0] != MARKER:
        return rice.decode(data, sizes, field)
    m = (n_units + 7) // 8
    if len(data) < 1 + m:
        raise ProtocolError(ErrorCode.MALFORMED, f"{field}: truncated unit mask")
    pad = 8 * m - n_units
    if pad and data[m] & ((1 << pad) - 1):
        raise ProtocolError(ErrorCode.MALFORMED, f"{field}: bad padding after the unit mask")
    used = np.unpackbits(np.frombuffer(data, dtype=np.uint8, count=m, offset=1), count=n_units)
    keep = used.view(bool)[units]
    out = np.zeros(units.size, dtype=np.int64)
    out[keep] = rice.decode(data[1 + m :], _kept_sizes(keep, sizes), field)
    return out


@lru_cache(maxsize=1024)
def _column_mask(
    mask: bytes, rows: int, k: int, sizes: tuple[int, ...]
) -> tuple[IntArray, list[int]] | None:
    """The values that a unit mask of an (rows, k) array keeps and the groups' kept
    sizes; None for bad padding. Masks repeat from batch to batch: this is cached."""
    if (8 - k % 8) % 8 and mask[-1] & ((1 << ((8 - k % 8) % 8)) - 1):
        return None
    used = np.unpackbits(np.frombuffer(mask, dtype=np.uint8), count=k).view(bool)
    keep = used[columns(rows, k)]
    index = np.flatnonzero(keep)
    index.flags.writeable = False
    return index, _kept_sizes(keep, sizes)


def decode_columns(blocks: Sequence[tuple[bytes, Sequence[int], int, int, str]]) -> list[IntArray]:
    """`decode` of several blocks (data, sizes, rows, k, field) of (rows, k) arrays whose
    units are their columns, their Rice blocks decoded together (`rice.decode_many`).
    A wrong block is decoded again alone, in order, for `decode`'s own error."""
    plain: list[tuple[bytes, Sequence[int], str]] = []
    scatter: list[tuple[IntArray, int] | None] = []
    for data, sizes, rows, k, field in blocks:
        if not data or data[0] != MARKER:
            plain.append((data, sizes, field))
            scatter.append(None)
            continue
        m = (k + 7) // 8
        found = _column_mask(data[1 : 1 + m], rows, k, tuple(sizes)) if len(data) > m else None
        if found is None:
            return _one_by_one(blocks)
        index, kept_sizes = found
        plain.append((data[1 + m :], kept_sizes, field))
        scatter.append((index, rows * k))
    try:
        coded = rice.decode_many(plain)
    except ProtocolError:
        return _one_by_one(blocks)
    out = []
    for values, where in zip(coded, scatter, strict=True):
        if where is None:
            out.append(values)
        else:
            full = np.zeros(where[1], dtype=np.int64)
            full[where[0]] = values
            out.append(full)
    return out


def _one_by_one(blocks: Sequence[tuple[bytes, Sequence[int], int, int, str]]) -> list[IntArray]:
    return [
        decode(data, sizes, columns(rows, k), k, field) for data, sizes, rows, k, field in blocks
    ]


@lru_cache(maxsize=256)
def columns(rows: int, k: int) -> IntArray:
    """The units of an (rows, k) array coded row-major: its columns (read-only)."""
    out = np.tile(np.arange(k, dtype=np.int64), rows)
    out.flags.writeable = False
    return out
