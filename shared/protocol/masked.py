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

import numpy as np
import numpy.typing as npt

from pliant.shared.errors import ProtocolError
from pliant.shared.protocol import rice
from pliant.shared.protocol.codes import ErrorCode

IntArray = npt.NDArray[np.int64]

MARKER = 0xFF
"""First byte of a masked block (never a Rice parameter)."""


def _kept_sizes(keep: npt.NDArray[np.bool_], sizes: Sequence[int]) -> list[int]:
    group = np.repeat(np.arange(len(sizes)), np.asarray(sizes, dtype=np.int64))
    return [int(c) for c in np.bincount(group[keep], minlength=len(sizes))]


def encode(values: IntArray, sizes: Sequence[int], units: IntArray, n_units: int) -> bytes:
    """values (N,) >= 0 in groups of `sizes`; units (N,) the unit (0..n_units-1) of each."""
    v = np.asarray(values, dtype=np.int64).ravel()
    plain = rice.encode(v, sizes)
    used = np.zeros(n_units, dtype=bool)
    used[units[v != 0]] = True
    if used.all():  # nothing to leave out: the masked form is the plain one and a mask
        return plain
    keep = used[units]
    masked = (
        bytes([MARKER])
        + np.packbits(used).tobytes()
        + rice.encode(v[keep], _kept_sizes(keep, sizes))
    )
    return masked if len(masked) < len(plain) else plain


def decode(
    data: bytes, sizes: Sequence[int], units: IntArray, n_units: int, field: str
) -> IntArray:
    """Inverse of `encode`: the N values, plain or masked block alike."""
    if not data or data[0] != MARKER:
        return rice.decode(data, sizes, field)
    m = (n_units + 7) // 8
    if len(data) < 1 + m:
        raise ProtocolError(ErrorCode.MALFORMED, f"{field}: truncated unit mask")
    bits = np.unpackbits(np.frombuffer(data[1 : 1 + m], dtype=np.uint8))
    if bits[n_units:].any():
        raise ProtocolError(ErrorCode.MALFORMED, f"{field}: bad padding after the unit mask")
    keep = bits[:n_units].astype(bool)[units]
    out = np.zeros(units.size, dtype=np.int64)
    out[keep] = rice.decode(data[1 + m :], _kept_sizes(keep, sizes), field)
    return out


def columns(rows: int, k: int) -> IntArray:
    """The units of an (rows, k) array coded row-major: its columns."""
    return np.tile(np.arange(k, dtype=np.int64), rows)
