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
import numpy as np
import numpy.typing as npt

from pliant.shared.errors import ProtocolError
from pliant.shared.protocol import snapshot_encoding as snap
from pliant.shared.protocol import upstream_encoding as up
from pliant.shared.protocol.checks import check_bool, check_int, check_tuple
from pliant.shared.protocol.codes import ErrorCode
from pliant.shared.protocol.messages import (
    MAX_AVATARS,
    MAX_BODIES,
    MAX_CONTACTS,
    MAX_PLAYER_ID,
    MAX_PROPS,
    MAX_STEP,
    MESSAGE_TYPES,
    PROTOCOL_VERSION,
    AvatarBodies,
    Bye,
    ContactEvent,
    Error,
    Hello,
    Message,
    Ping,
    PlayerId,
    Pong,
    PropPose,
    Refuse,
    Snapshot,
    Upstream,
    Welcome,
    check_upstream_counts,
)

Array = npt.NDArray[np.float64]
Wire = dict[str, Any]

MAX_MESSAGE_BYTES = 256 * 1024
"""The largest frame either side sends or accepts."""


class StreamGap(ProtocolError):
    """A delta-coded Upstream batch that does not continue the stream this end holds
    (`malformed`): after frames were dropped, the peer could not have known."""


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


# --- arrays ------------------------------------------------------------------------------


def _to_bin(values: Array | list[int], dtype: str) -> bytes:
    return np.ascontiguousarray(values, dtype=dtype).tobytes()


def _from_bin(value: object, field: str, dtype: str, count: int) -> Array:
    if type(value) is not bytes:
        raise ProtocolError(ErrorCode.BAD_TYPE, f"{field} must be bin")
    size = np.dtype(dtype).itemsize
    if len(value) != count * size:
        raise ProtocolError(
            ErrorCode.BAD_SHAPE, f"{field} has {len(value)} bytes, expected {count * size}"
        )
    out: Array = np.frombuffer(value, dtype=dtype).astype(np.float64)
    return out


def _bytes(value: object, field: str) -> bytes:
    if type(value) is not bytes:
        raise ProtocolError(ErrorCode.BAD_TYPE, f"{field} must be bin")
    return value


# --- encoding ----------------------------------------------------------------------------


def encode(
    msg: Message,
    *,
    snapshots: snap.SnapshotHistory | None = None,
    upstream: up.UpstreamHistory | None = None,
) -> bytes:
    """The frame for `msg`. With a history, a Snapshot (`snapshots`) or an Upstream batch
    (`upstream`) is coded against the earlier frames of its stream and then recorded in
    it; without one, every avatar and batch is key-coded (decodable on its own)."""
    encoder = _ENCODERS.get(type(msg))
    if encoder is None:
        raise ProtocolError(ErrorCode.BAD_TYPE, f"cannot encode a {type(msg).__name__}")
    wire: Wire = {"t": type(msg).__name__, "v": PROTOCOL_VERSION}
    commit = encoder(msg, wire, upstream if isinstance(msg, Upstream) else snapshots)
    data: bytes = msgpack.packb(wire, use_bin_type=True)
    if len(data) > MAX_MESSAGE_BYTES:
        raise ProtocolError(
            ErrorCode.TOO_LARGE, f"{wire['t']} is {len(data)} bytes, max {MAX_MESSAGE_BYTES}"
        )
    if commit is not None:
        commit()
    return data


Commit = Callable[[], None] | None


def _put_optional(wire: Wire, name: str, value: object) -> None:
    if value is not None:
        wire[name] = value


def _enc_hello(m: Any, w: Wire, _: Any) -> Commit:
    w["protocol_version"] = m.protocol_version
    w["player_name"] = m.player_name
    _put_optional(w, "avatar", None if m.avatar is None else dict(m.avatar))
    _put_optional(w, "avatar_hash", m.avatar_hash)
    _put_optional(w, "token", m.token)
    w["mode"] = m.mode
    w["method"] = m.method
    _put_optional(w, "resume_id", m.resume_id)
    return None


def _enc_welcome(m: Any, w: Wire, _: Any) -> Commit:
    w["player_id"] = m.player_id
    w["resume_id"] = m.resume_id
    w["avatar_mjcf"] = m.avatar_mjcf
    w["avatar_hash"] = m.avatar_hash
    w["timestep"] = m.timestep
    w["gains"] = {name: _to_bin(values, "<f8") for name, values in m.gains.items()}
    w["joint_names"] = list(m.joint_names)
    w["server_step"] = m.server_step
    w["server_time"] = float(m.server_time)
    w["snapshot_rate"] = float(m.snapshot_rate)
    w["torque_limits"] = _to_bin(m.torque_limits, "<f8")
    return None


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


def _enc_upstream(m: Any, w: Wire, history: up.UpstreamHistory | None) -> Commit:
    e = m.encoding
    n, nq = m.targets.shape
    arrays = _upstream_arrays(m)
    widths = {name: values.shape[1] for name, (values, _) in arrays.items()}
    previous = None if history is None else history.previous(m.first_step, e, widths)
    w["first_step"] = m.first_step
    w["n"] = n
    w["nq"] = nq
    w["nv"] = 0 if m.torques is None else m.torques.shape[1]
    w["encoding"] = e.as_wire()
    w["delta"] = previous is not None
    tails = {}
    for name, (values, bits) in arrays.items():
        prev = None if previous is None else previous[name]
        w[name], tails[name] = up.pack(values, bits, e.order, f"Upstream.{name}", prev)
    if history is None:
        return None
    return lambda: history.commit(m.first_step + n, e, tails)


def _enc_snapshot(m: Any, w: Wire, history: snap.SnapshotHistory | None) -> Commit:
    w["tick"] = m.tick
    w["server_time"] = float(m.server_time)
    if m.full:
        w["full"] = True
    w["encoding"] = m.encoding.as_wire()
    frames: dict[int, snap.Frame] = {}
    avatars = []
    for b in m.bodies:
        nb = b.positions.shape[0]
        previous = (
            [] if history is None or m.full else history.previous(b.player_id, m.encoding, nb)
        )
        mode, payload, frames[b.player_id] = snap.encode_avatar(
            b.positions, b.quaternions, m.encoding, previous
        )
        avatars.append([b.player_id, nb, mode, payload])
    w["bodies"] = avatars
    if m.props:
        w["props"] = {
            "names": [p.name for p in m.props],
            "positions": _to_bin(np.array([p.position for p in m.props]), "<f4"),
            "quaternions": _to_bin(np.array([p.quaternion for p in m.props]), "<f4"),
        }
    if m.contacts:
        w["contacts"] = {
            "player_id": _to_bin([c.player_id for c in m.contacts], "<u2"),
            "body": _to_bin([c.body for c in m.contacts], "<u2"),
            "force": _to_bin(np.array([c.force for c in m.contacts]), "<f4"),
            "position": _to_bin(np.array([c.position for c in m.contacts]), "<f4"),
        }
    if m.joined:
        w["joined"] = list(m.joined)
    if m.left:
        w["left"] = list(m.left)
    if history is None:
        return None
    return lambda: history.commit(m.encoding, m.full, frames, tuple(m.left))


def _enc_fields(*names: str) -> Callable[[Any, Wire, Any], Commit]:
    def enc(m: Any, w: Wire, _: Any) -> Commit:
        for name in names:
            value = getattr(m, name)
            w[name] = float(value) if name.endswith("_time") else value
        return None

    return enc


_ENCODERS: dict[type, Callable[[Any, Wire, Any], Commit]] = {
    Hello: _enc_hello,
    Welcome: _enc_welcome,
    Refuse: _enc_fields("code", "message"),
    Upstream: _enc_upstream,
    Snapshot: _enc_snapshot,
    Ping: _enc_fields("client_time"),
    Pong: _enc_fields("client_time", "server_time"),
    Error: _enc_fields("code", "message"),
    Bye: _enc_fields("reason"),
}


# --- decoding ----------------------------------------------------------------------------


class _Fields:
    """The fields of one frame; `done` rejects any that nobody read."""

    def __init__(self, wire: dict[Any, Any], type_name: str):
        self._wire = wire
        self._type = type_name
        self._seen = {"t", "v"}

    def get(self, name: str) -> Any:
        if name not in self._wire:
            raise ProtocolError(ErrorCode.MALFORMED, f"{self._type}.{name} is missing")
        self._seen.add(name)
        return self._wire[name]

    def opt(self, name: str, default: Any = None) -> Any:
        self._seen.add(name)
        value = self._wire.get(name, default)
        return default if value is None else value

    def done(self) -> None:
        extra = sorted(str(k) for k in self._wire if k not in self._seen)
        if extra:
            raise ProtocolError(ErrorCode.MALFORMED, f"{self._type} has unknown fields {extra}")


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
    fields = _Fields(wire, type_name)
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


Decoded = tuple[Message, Commit]


def _dec_hello(f: _Fields, _: Any) -> Decoded:
    msg = Hello(
        protocol_version=f.get("protocol_version"),
        player_name=f.get("player_name"),
        avatar=f.opt("avatar"),
        avatar_hash=f.opt("avatar_hash"),
        token=f.opt("token"),
        mode=f.get("mode"),
        method=f.opt("method", "PLIANT"),
        resume_id=f.opt("resume_id"),
    )
    return msg, None


def _dec_welcome(f: _Fields, _: Any) -> Decoded:
    raw_gains = f.get("gains")
    if not isinstance(raw_gains, dict):
        raise ProtocolError(ErrorCode.BAD_TYPE, "Welcome.gains must be a map")
    gains = {}
    for name, value in raw_gains.items():
        data = _bytes(value, f"Welcome.gains.{name}")
        gains[name] = _from_bin(data, f"Welcome.gains.{name}", "<f8", len(data) // 8)
    limits = _bytes(f.get("torque_limits"), "Welcome.torque_limits")
    msg = Welcome(
        player_id=f.get("player_id"),
        resume_id=f.get("resume_id"),
        avatar_mjcf=f.get("avatar_mjcf"),
        avatar_hash=f.get("avatar_hash"),
        timestep=f.get("timestep"),
        gains=gains,
        joint_names=f.get("joint_names"),
        server_step=f.get("server_step"),
        server_time=f.get("server_time"),
        snapshot_rate=f.get("snapshot_rate"),
        torque_limits=_from_bin(limits, "Welcome.torque_limits", "<f8", len(limits) // 8),
    )
    return msg, None


def _dec_upstream(f: _Fields, history: up.UpstreamHistory | None) -> Decoded:
    first_step = check_int(f.get("first_step"), "Upstream.first_step", 0, MAX_STEP)
    n = check_int(f.get("n"), "Upstream.n", 0, 2**31)
    nq = check_int(f.get("nq"), "Upstream.nq", 0, 2**31)
    nv = check_int(f.get("nv"), "Upstream.nv", 0, 2**31)
    check_upstream_counts(n, nq, nv)  # the one check of the counts: the arrays follow them
    raw = check_tuple(f.get("encoding"), "Upstream.encoding", 5)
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
    values: dict[str, Array] = {}
    tails = {}
    for name, (k, bits) in widths.items():
        data = _bytes(f.get(name), f"Upstream.{name}")
        prev = None if previous is None else previous[name]
        values[name], tails[name] = up.unpack(data, n, k, bits, e.order, f"Upstream.{name}", prev)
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


def _dec_snapshot(f: _Fields, history: snap.SnapshotHistory | None) -> Decoded:
    raw_enc = check_tuple(f.get("encoding"), "Snapshot.encoding", 2)
    if len(raw_enc) != 2:
        raise ProtocolError(ErrorCode.MALFORMED, "Snapshot.encoding must have 2 integers")
    encoding = snap.SnapshotEncoding(*raw_enc)
    full = f.opt("full", False)
    frames: dict[int, snap.Frame] = {}
    bodies = []
    for i, entry in enumerate(check_tuple(f.get("bodies"), "Snapshot.bodies", MAX_AVATARS)):
        where = f"Snapshot.bodies[{i}]"
        if not isinstance(entry, list) or len(entry) != 4:
            raise ProtocolError(ErrorCode.MALFORMED, f"{where} must be [player_id, nb, mode, bin]")
        pid = check_int(entry[0], f"{where}.player_id", 0, MAX_PLAYER_ID)
        nb = check_int(entry[1], f"{where}.nb", 1, MAX_BODIES)
        mode = check_int(entry[2], f"{where}.mode", 0, 2)
        if full is True and mode != snap.KEY:
            raise ProtocolError(ErrorCode.MALFORMED, f"{where}: a full snapshot is key-coded")
        if pid in frames:
            raise ProtocolError(ErrorCode.MALFORMED, "Snapshot.bodies repeats a player")
        previous = [] if history is None else history.previous(pid, encoding, nb)
        frame = snap.decode_avatar(_bytes(entry[3], where), nb, mode, encoding, previous)
        frames[pid] = frame
        pos, quat = snap.frame_to_float(frame, encoding)
        bodies.append(AvatarBodies(PlayerId(pid), pos, quat))
    props: list[PropPose] = []
    raw_props = f.opt("props", {})
    if not isinstance(raw_props, dict):
        raise ProtocolError(ErrorCode.BAD_TYPE, "Snapshot.props must be a map")
    if raw_props:
        names = check_tuple(raw_props.get("names"), "Snapshot.props.names", MAX_PROPS)
        k = len(names)
        pos = _from_bin(raw_props.get("positions"), "Snapshot.props.positions", "<f4", 3 * k)
        quat = _from_bin(raw_props.get("quaternions"), "Snapshot.props.quaternions", "<f4", 4 * k)
        if set(raw_props) != {"names", "positions", "quaternions"}:
            raise ProtocolError(ErrorCode.MALFORMED, "Snapshot.props has unknown fields")
        props = [
            PropPose(name, p, q)
            for name, p, q in zip(names, pos.reshape(k, 3), quat.reshape(k, 4), strict=True)
        ]
    contacts: list[ContactEvent] = []
    raw_contacts = f.opt("contacts", {})
    if not isinstance(raw_contacts, dict):
        raise ProtocolError(ErrorCode.BAD_TYPE, "Snapshot.contacts must be a map")
    if raw_contacts:
        ids = _bytes(raw_contacts.get("player_id"), "Snapshot.contacts.player_id")
        k = len(ids) // 2
        if k > MAX_CONTACTS:
            raise ProtocolError(ErrorCode.TOO_LARGE, f"Snapshot has {k} contacts")
        cols = {
            name: _from_bin(raw_contacts.get(name), f"Snapshot.contacts.{name}", dtype, count)
            for name, dtype, count in (
                ("player_id", "<u2", k),
                ("body", "<u2", k),
                ("force", "<f4", k),
                ("position", "<f4", 3 * k),
            )
        }
        if set(raw_contacts) != set(cols):
            raise ProtocolError(ErrorCode.MALFORMED, "Snapshot.contacts has unknown fields")
        points = cols["position"].reshape(k, 3)
        contacts = [
            ContactEvent(
                PlayerId(int(cols["player_id"][i])),
                int(cols["body"][i]),
                float(cols["force"][i]),
                (float(points[i, 0]), float(points[i, 1]), float(points[i, 2])),
            )
            for i in range(k)
        ]
    left = f.opt("left", [])
    msg = Snapshot(
        tick=f.get("tick"),
        server_time=f.get("server_time"),
        bodies=bodies,
        props=props,
        contacts=contacts,
        full=full,
        joined=f.opt("joined", []),
        left=left,
        encoding=encoding,
    )
    if history is None:
        return msg, None
    return msg, lambda: history.commit(encoding, msg.full, frames, tuple(msg.left))


def _dec_fields(cls: Callable[..., Message], *names: str) -> Callable[[_Fields, Any], Decoded]:
    def dec(f: _Fields, _: Any) -> Decoded:
        return cls(*(f.get(name) for name in names)), None

    return dec


_DECODERS: dict[str, Callable[[_Fields, Any], Decoded]] = {
    "Hello": _dec_hello,
    "Welcome": _dec_welcome,
    "Refuse": _dec_fields(Refuse, "code", "message"),
    "Upstream": _dec_upstream,
    "Snapshot": _dec_snapshot,
    "Ping": _dec_fields(Ping, "client_time"),
    "Pong": _dec_fields(Pong, "client_time", "server_time"),
    "Error": _dec_fields(Error, "code", "message"),
    "Bye": _dec_fields(Bye, "reason"),
}
