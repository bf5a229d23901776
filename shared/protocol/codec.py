"""Messages <-> bytes: one msgpack map per WebSocket binary frame.

Every frame is a map whose first keys are "t" (the type name) and "v" (PROTOCOL_VERSION),
then the type's fields in the order docs/protocol.md lists them; optional fields that are
None or empty are left out. Arrays are msgpack bin: little-endian float64 for the handshake
(`Welcome`), float32 / uint16 for props and contacts, and the Rice-coded fixed-point blocks
of `upstream_encoding` and `snapshot_encoding` for the two high-rate messages.

`decode` checks everything and raises only ProtocolError. Snapshots may be coded against
the previous snapshots of the same stream: pass the stream's `SnapshotHistory` to both
`encode` and `decode` (the connection objects do).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import msgpack

from pliant.shared.errors import ProtocolError
from pliant.shared.protocol import snapshot_encoding as snap
from pliant.shared.protocol import upstream_encoding as up
from pliant.shared.protocol.codes import ErrorCode
from pliant.shared.protocol.handshake_fields import (
    decode_hello,
    decode_welcome,
    encode_hello,
    encode_welcome,
)
from pliant.shared.protocol.messages import (
    MESSAGE_TYPES,
    PROTOCOL_VERSION,
    Bye,
    Error,
    Hello,
    Message,
    Ping,
    Pong,
    Refuse,
    Snapshot,
    Upstream,
    Welcome,
)
from pliant.shared.protocol.snapshot_fields import AvatarCache, decode_snapshot, encode_snapshot
from pliant.shared.protocol.upstream_fields import StreamGap, decode_upstream, encode_upstream
from pliant.shared.protocol.wire_fields import Commit, Decoded, Fields, Wire

__all__ = ["MAX_MESSAGE_BYTES", "StreamGap", "decode", "encode"]

MAX_MESSAGE_BYTES = 256 * 1024
"""The largest frame either side sends or accepts."""


class _RepeatedKey(Exception):
    def __init__(self, key: object) -> None:
        super().__init__(key)
        self.key = key


def _unique_map(pairs: list[tuple[Any, Any]]) -> dict[Any, Any]:
    """A msgpack map as a dict, refusing a key that comes twice (a second `t` would
    otherwise silently turn one message into another)."""
    out = dict(pairs)
    if len(out) != len(pairs):
        seen: set[Any] = set()
        for key, _ in pairs:
            if key in seen:
                raise _RepeatedKey(key)
            seen.add(key)
    return out


def encode(
    msg: Message,
    *,
    snapshots: snap.SnapshotHistory | None = None,
    upstream: up.UpstreamHistory | None = None,
    avatars: AvatarCache | None = None,
) -> bytes:
    """The frame for `msg`. With a history, a Snapshot (`snapshots`) or an Upstream batch
    (`upstream`) is coded against the earlier frames of its stream and then recorded in
    it; without one, every avatar and batch is key-coded (decodable on its own).
    `avatars`: a Snapshot's avatars already coded for other streams (`broadcast`)."""
    encoder = _ENCODERS.get(type(msg))
    if encoder is None:
        raise ProtocolError(ErrorCode.BAD_TYPE, f"cannot encode a {type(msg).__name__}")
    wire: Wire = {"t": type(msg).__name__, "v": PROTOCOL_VERSION}
    if isinstance(msg, Snapshot):
        commit = encode_snapshot(msg, wire, snapshots, avatars)
    else:
        commit = encoder(msg, wire, upstream)
    data: bytes = msgpack.packb(wire, use_bin_type=True)
    if len(data) > MAX_MESSAGE_BYTES:
        raise ProtocolError(
            ErrorCode.TOO_LARGE, f"{wire['t']} is {len(data)} bytes, max {MAX_MESSAGE_BYTES}"
        )
    if commit is not None:
        commit()
    return data


def _enc_fields(*names: str) -> Callable[[Any, Wire, Any], Commit]:
    def enc(m: Any, w: Wire, _: Any) -> Commit:
        for name in names:
            value = getattr(m, name)
            w[name] = float(value) if name.endswith("_time") else value
        return None

    return enc


_ENCODERS: dict[type, Callable[[Any, Wire, Any], Commit]] = {
    Hello: encode_hello,
    Welcome: encode_welcome,
    Refuse: _enc_fields("code", "message"),
    Upstream: encode_upstream,
    Snapshot: encode_snapshot,
    Ping: _enc_fields("client_time"),
    Pong: _enc_fields("client_time", "server_time"),
    Error: _enc_fields("code", "message"),
    Bye: _enc_fields("reason"),
}


def decode(
    data: bytes,
    *,
    snapshots: snap.SnapshotHistory | None = None,
    upstream: up.UpstreamHistory | None = None,
) -> Message:
    """The message in one frame; raises ProtocolError (and nothing else) if it is invalid.

    A delta-coded Snapshot or Upstream batch needs its stream's history (`snapshots`,
    `upstream`), which is updated only when the whole frame decodes."""
    if not isinstance(data, bytes | bytearray | memoryview):
        raise ProtocolError(ErrorCode.BAD_TYPE, "a frame must be bytes")
    if len(data) > MAX_MESSAGE_BYTES:
        raise ProtocolError(
            ErrorCode.TOO_LARGE, f"frame of {len(data)} bytes, max {MAX_MESSAGE_BYTES}"
        )
    try:
        wire = msgpack.unpackb(
            bytes(data),
            raw=False,
            strict_map_key=True,
            use_list=True,
            object_pairs_hook=_unique_map,
        )
    except _RepeatedKey as exc:
        raise ProtocolError(ErrorCode.MALFORMED, f"a map repeats the key {exc.key!r}") from None
    except Exception as exc:  # msgpack raises many kinds: all mean the same here
        raise ProtocolError(ErrorCode.MALFORMED, f"not a msgpack frame ({exc})") from None
    if not isinstance(wire, dict):
        raise ProtocolError(ErrorCode.MALFORMED, "a frame must be a msgpack map")
    type_name = wire.get("t")
    if type(type_name) is not str or type_name not in MESSAGE_TYPES:
        raise ProtocolError(ErrorCode.BAD_TYPE, f"unknown message type {type_name!r}")
    version = wire.get("v")
    if version != PROTOCOL_VERSION or type(version) is not int:
        raise ProtocolError(
            ErrorCode.VERSION_MISMATCH, f"version {version!r}, this end speaks {PROTOCOL_VERSION}"
        )
    fields = Fields(wire, type_name)
    try:
        history = upstream if type_name == "Upstream" else snapshots
        msg, commit = _DECODERS[type_name](fields, history)
    except ProtocolError:
        raise
    except Exception as exc:  # a wire value of a type no check foresaw
        raise ProtocolError(ErrorCode.MALFORMED, f"{type_name}: {exc!r}") from None
    fields.done()
    if commit is not None:
        commit()
    return msg


def _dec_fields(cls: Callable[..., Message], *names: str) -> Callable[[Fields, Any], Decoded]:
    def dec(f: Fields, _: Any) -> Decoded:
        return cls(*(f.get(name) for name in names)), None

    return dec


_DECODERS: dict[str, Callable[[Fields, Any], Decoded]] = {
    "Hello": decode_hello,
    "Welcome": decode_welcome,
    "Refuse": _dec_fields(Refuse, "code", "message"),
    "Upstream": decode_upstream,
    "Snapshot": decode_snapshot,
    "Ping": _dec_fields(Ping, "client_time"),
    "Pong": _dec_fields(Pong, "client_time", "server_time"),
    "Error": _dec_fields(Error, "code", "message"),
    "Bye": _dec_fields(Bye, "reason"),
}
