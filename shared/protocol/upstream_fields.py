"""The Upstream batch's fields on the wire (docs/protocol.md, "Upstream"): its arrays
coded against the connection's `UpstreamHistory` (`upstream_encoding`).

A key batch carries its `encoding` (omitted when it is the default) and `column_bits`
(omitted when there are no per-column offsets); a delta batch carries neither: it has the
encoding of the stream it continues (protocol version 3)."""

from __future__ import annotations

from typing import Any

from pliant.shared.errors import ProtocolError
from pliant.shared.protocol import upstream_encoding as up
from pliant.shared.protocol.checks import check_bool, check_int, check_tuple
from pliant.shared.protocol.codes import ErrorCode
from pliant.shared.protocol.messages import (
    MAX_STEP,
    Upstream,
    check_upstream_counts,
)
from pliant.shared.protocol.wire_fields import (
    Array,
    Commit,
    Decoded,
    Fields,
    Wire,
    as_bytes,
)

DEFAULT_WIRE = up.UpstreamEncoding().as_wire()
"""`encoding` is omitted when it is the default (and in every delta batch)."""


class StreamGap(ProtocolError):
    """A delta-coded Upstream batch that does not continue the stream this end holds
    (`malformed`): after frames were dropped, the peer could not have known."""


def _upstream_arrays(m: Upstream) -> dict[str, Array]:
    """name -> values (n, k), in wire order."""
    arrays = {"targets": m.targets, "k_stiff": m.k_stiff[:, None]}
    if m.torques is not None:
        arrays["torques"] = m.torques
    if m.target_velocities is not None:
        arrays["target_velocities"] = m.target_velocities
    return arrays


def _layout(e: up.UpstreamEncoding, names: list[str]) -> tuple[list[up.Bits], list[int]]:
    """The bits and the prediction order of each of `names` under `e`."""
    orders = dict(zip(up.ARRAYS, e.orders(), strict=True))
    return [e.bits(name) for name in names], [orders[name] for name in names]


def encode_upstream(m: Any, w: Wire, history: up.UpstreamHistory | None) -> Commit:
    e = m.encoding
    n, nq = m.targets.shape
    arrays = _upstream_arrays(m)
    widths = {name: values.shape[1] for name, values in arrays.items()}
    previous = None if history is None else history.previous(m.first_step, e, widths)
    w["first_step"] = m.first_step
    w["n"] = n
    w["nq"] = nq
    w["nv"] = 0 if m.torques is None else m.torques.shape[1]
    if previous is None:  # a key batch says how it is coded; a delta batch continues
        if e.as_wire() != DEFAULT_WIRE:
            w["encoding"] = e.as_wire()
        offsets = e.offsets_wire()
        if offsets is not None:
            w["column_bits"] = offsets
    w["delta"] = previous is not None
    names = list(arrays)
    bits, orders = _layout(e, names)
    packed = up.pack_arrays(
        list(arrays.values()),
        bits,
        orders,
        [f"Upstream.{name}" for name in names],
        [None if previous is None else previous[name] for name in names],
    )
    tails = {}
    for name, (block, tail) in zip(names, packed, strict=True):
        w[name], tails[name] = block, tail
    if history is None:
        return None
    return lambda: history.commit(m.first_step + n, e, tails)


def _key_encoding(f: Fields) -> up.UpstreamEncoding:
    raw = check_tuple(f.opt("encoding", DEFAULT_WIRE), "Upstream.encoding", 7)
    if len(raw) not in (5, 7):
        raise ProtocolError(ErrorCode.MALFORMED, "Upstream.encoding must have 5 or 7 integers")
    columns = f.opt("column_bits")
    offsets = None
    if columns is not None:
        parts = check_tuple(columns, "Upstream.column_bits", 3)
        if len(parts) != 3:
            raise ProtocolError(ErrorCode.MALFORMED, "Upstream.column_bits must have 3 bins")
        offsets = [as_bytes(p, "Upstream.column_bits") for p in parts]
    return up.UpstreamEncoding.from_wire(list(raw), offsets)


def decode_upstream(f: Fields, history: up.UpstreamHistory | None) -> Decoded:
    first_step = check_int(f.get("first_step"), "Upstream.first_step", 0, MAX_STEP)
    n = check_int(f.get("n"), "Upstream.n", 0, 2**31)
    nq = check_int(f.get("nq"), "Upstream.nq", 0, 2**31)
    nv = check_int(f.get("nv"), "Upstream.nv", 0, 2**31)
    check_upstream_counts(n, nq, nv)  # the one check of the counts: the arrays follow them
    delta = check_bool(f.get("delta"), "Upstream.delta")
    if delta:
        if f.opt("encoding") is not None or f.opt("column_bits") is not None:
            raise ProtocolError(
                ErrorCode.MALFORMED, "Upstream: a delta batch has the encoding of its stream"
            )
        e = None if history is None else history.encoding
    else:
        e = _key_encoding(f)
    velocities = f.opt("target_velocities") is not None
    if nv == 0 and f.opt("torques") is not None:
        raise ProtocolError(ErrorCode.BAD_SHAPE, "Upstream.torques present with nv=0")
    widths = {"targets": nq, "k_stiff": 1}
    if nv:
        widths["torques"] = nv
    if velocities:
        widths["target_velocities"] = nq
    previous = None
    if delta:
        previous = None if history is None or e is None else history.previous(first_step, e, widths)
        if previous is None:
            raise StreamGap(
                ErrorCode.MALFORMED, "Upstream: a delta batch that does not continue the stream"
            )
    assert e is not None
    e.check_widths(nq, nv, velocities)
    names = list(widths)
    bits, orders = _layout(e, names)
    unpacked = up.unpack_arrays(
        [as_bytes(f.get(name), f"Upstream.{name}") for name in names],
        n,
        list(widths.values()),
        bits,
        orders,
        [f"Upstream.{name}" for name in names],
        [None if previous is None else previous[name] for name in names],
    )
    values: dict[str, Array] = {}
    tails = {}
    for name, (array, tail) in zip(names, unpacked, strict=True):
        values[name], tails[name] = array, tail
    msg = Upstream.decoded(
        first_step,
        values["targets"],
        values["k_stiff"][:, 0],
        values.get("torques"),
        values.get("target_velocities"),
        e,
    )
    if history is None:
        return msg, None
    return msg, lambda: history.commit(first_step + n, e, tails)
