"""The Upstream batch's fields on the wire (docs/protocol.md, "Upstream"): its arrays
coded against the connection's `UpstreamHistory` (`upstream_encoding`)."""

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
"""`encoding` is omitted when it is the default."""


class StreamGap(ProtocolError):
    """A delta-coded Upstream batch that does not continue the stream this end holds
    (`malformed`): after frames were dropped, the peer could not have known."""


def _upstream_arrays(m: Upstream) -> dict[str, tuple[Array, int]]:
    """name -> (values (n, k), fractional bits), in wire order."""
    e = m.encoding
    arrays = {
        "targets": (m.targets, e.target_bits),
        "k_stiff": (m.k_stiff[:, None], e.stiffness_bits),
    }
    if m.torques is not None:
        arrays["torques"] = (m.torques, e.torque_bits)
    if m.target_velocities is not None:
        arrays["target_velocities"] = (m.target_velocities, e.velocity_bits)
    return arrays


def encode_upstream(m: Any, w: Wire, history: up.UpstreamHistory | None) -> Commit:
    e = m.encoding
    n, nq = m.targets.shape
    arrays = _upstream_arrays(m)
    widths = {name: values.shape[1] for name, (values, _) in arrays.items()}
    previous = None if history is None else history.previous(m.first_step, e, widths)
    w["first_step"] = m.first_step
    w["n"] = n
    w["nq"] = nq
    w["nv"] = 0 if m.torques is None else m.torques.shape[1]
    if e != up.UpstreamEncoding():
        w["encoding"] = e.as_wire()
    w["delta"] = previous is not None
    names = list(arrays)
    packed = up.pack_arrays(
        [values for values, _ in arrays.values()],
        [bits for _, bits in arrays.values()],
        e.order,
        [f"Upstream.{name}" for name in names],
        [None if previous is None else previous[name] for name in names],
    )
    tails = {}
    for name, (block, tail) in zip(names, packed, strict=True):
        w[name], tails[name] = block, tail
    if history is None:
        return None
    return lambda: history.commit(m.first_step + n, e, tails)


def decode_upstream(f: Fields, history: up.UpstreamHistory | None) -> Decoded:
    first_step = check_int(f.get("first_step"), "Upstream.first_step", 0, MAX_STEP)
    n = check_int(f.get("n"), "Upstream.n", 0, 2**31)
    nq = check_int(f.get("nq"), "Upstream.nq", 0, 2**31)
    nv = check_int(f.get("nv"), "Upstream.nv", 0, 2**31)
    check_upstream_counts(n, nq, nv)  # the one check of the counts: the arrays follow them
    raw = check_tuple(f.opt("encoding", DEFAULT_WIRE), "Upstream.encoding", 5)
    if len(raw) != 5:
        raise ProtocolError(ErrorCode.MALFORMED, "Upstream.encoding must have 5 integers")
    e = up.UpstreamEncoding.from_wire(list(raw))
    delta = check_bool(f.get("delta"), "Upstream.delta")
    widths = {"targets": (nq, e.target_bits), "k_stiff": (1, e.stiffness_bits)}
    if nv:
        widths["torques"] = (nv, e.torque_bits)
    elif f.opt("torques") is not None:
        raise ProtocolError(ErrorCode.BAD_SHAPE, "Upstream.torques present with nv=0")
    if f.opt("target_velocities") is not None:
        widths["target_velocities"] = (nq, e.velocity_bits)
    previous = None
    if delta:
        want = {name: k for name, (k, _) in widths.items()}
        previous = None if history is None else history.previous(first_step, e, want)
        if previous is None:
            raise StreamGap(
                ErrorCode.MALFORMED, "Upstream: a delta batch that does not continue the stream"
            )
    names = list(widths)
    unpacked = up.unpack_arrays(
        [as_bytes(f.get(name), f"Upstream.{name}") for name in names],
        n,
        [k for k, _ in widths.values()],
        [bits for _, bits in widths.values()],
        e.order,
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
