"""The Snapshot's fields on the wire (docs/protocol.md, "Snapshot"): the avatars'
bodies coded against the connection's `SnapshotHistory` (`snapshot_encoding`), props and
contacts as little-endian float32 / uint16 columns."""

from __future__ import annotations

from typing import Any

import numpy as np

from pliant.shared.errors import ProtocolError
from pliant.shared.protocol import snapshot_encoding as snap
from pliant.shared.protocol.checks import check_int, check_tuple
from pliant.shared.protocol.codes import ErrorCode
from pliant.shared.protocol.messages import (
    MAX_AVATARS,
    MAX_BODIES,
    MAX_CONTACTS,
    MAX_PLAYER_ID,
    MAX_PROPS,
    MAX_STEP,
    AvatarBodies,
    ContactEvent,
    PlayerId,
    PropPose,
    Snapshot,
)
from pliant.shared.protocol.wire_fields import (
    Commit,
    Decoded,
    Fields,
    Wire,
    as_bytes,
    from_bin,
    to_bin,
)

DEFAULT_WIRE = snap.SnapshotEncoding().as_wire()
"""`encoding` is omitted when it is the default."""


AvatarCache = dict[tuple[object, ...], tuple[int, bytes, snap.Frame]]
"""One snapshot's avatars as already coded for some stream: (player, coarseness, the
frames predicted from) -> (mode, payload, frame). `connection.broadcast` shares one
between the streams it encodes one snapshot for, so that viewers who see an avatar
alike cost one encoding of it."""


def encode_snapshot(
    m: Any, w: Wire, history: snap.SnapshotHistory | None, cache: AvatarCache | None = None
) -> Commit:
    w["tick"] = m.tick
    w["server_time"] = float(m.server_time)
    if m.echo is not None:
        w["echo"] = m.echo
    if m.full:
        w["full"] = True
    if m.encoding != snap.SnapshotEncoding():
        w["encoding"] = m.encoding.as_wire()
    frames: dict[int, snap.Frame] = {}
    avatars: list[list[Any]] = []
    coarse = m.coarse or (0,) * len(m.bodies)
    for b, c in zip(m.bodies, coarse, strict=True):
        nb = b.positions.shape[0]
        previous = (
            [] if history is None or m.full else history.previous(b.player_id, m.encoding, nb, c)
        )
        key = (b.player_id, c, m.encoding, tuple(f.key for f in previous))
        coded = None if cache is None else cache.get(key)
        if coded is None:
            coded = snap.encode_avatar(b.positions, b.quaternions, m.encoding, previous, c)
            if cache is not None:
                cache[key] = coded
        mode, payload, frames[b.player_id] = coded
        avatars.append(
            [b.player_id, nb, mode, payload, c] if c else [b.player_id, nb, mode, payload]
        )
    w["bodies"] = avatars
    if m.props:
        w["props"] = {
            "names": [p.name for p in m.props],
            "positions": to_bin(np.array([p.position for p in m.props]), "<f4"),
            "quaternions": to_bin(np.array([p.quaternion for p in m.props]), "<f4"),
        }
    if m.contacts:
        w["contacts"] = {
            "player_id": to_bin([c.player_id for c in m.contacts], "<u2"),
            "body": to_bin([c.body for c in m.contacts], "<u2"),
            "force": to_bin(np.array([c.force for c in m.contacts]), "<f4"),
            "position": to_bin(np.array([c.position for c in m.contacts]), "<f4"),
        }
    if m.joined:
        w["joined"] = list(m.joined)
    if m.left:
        w["left"] = list(m.left)
    if history is None:
        return None
    return lambda: history.commit(m.encoding, m.full, frames, tuple(m.left))


def decode_snapshot(f: Fields, history: snap.SnapshotHistory | None) -> Decoded:
    raw_enc = check_tuple(f.opt("encoding", DEFAULT_WIRE), "Snapshot.encoding", 2)
    if len(raw_enc) != 2:
        raise ProtocolError(ErrorCode.MALFORMED, "Snapshot.encoding must have 2 integers")
    encoding = snap.SnapshotEncoding(*raw_enc)
    full = f.opt("full", False)
    echo = f.opt("echo", None)
    if echo is not None:
        check_int(echo, "Snapshot.echo", 0, MAX_STEP)
    frames: dict[int, snap.Frame] = {}
    bodies = []
    coarse: list[int] = []
    for i, entry in enumerate(check_tuple(f.get("bodies"), "Snapshot.bodies", MAX_AVATARS)):
        where = f"Snapshot.bodies[{i}]"
        if not isinstance(entry, list) or len(entry) not in (4, 5):
            raise ProtocolError(
                ErrorCode.MALFORMED, f"{where} must be [player_id, nb, mode, bin(, coarse)]"
            )
        pid = check_int(entry[0], f"{where}.player_id", 0, MAX_PLAYER_ID)
        nb = check_int(entry[1], f"{where}.nb", 1, MAX_BODIES)
        mode = check_int(entry[2], f"{where}.mode", 0, snap.MAX_MODE)
        c = snap.check_coarse(entry[4], f"{where}.coarse") if len(entry) == 5 else 0
        coarse.append(c)
        if full is True and mode != snap.KEY:
            raise ProtocolError(ErrorCode.MALFORMED, f"{where}: a full snapshot is key-coded")
        if pid in frames:
            raise ProtocolError(ErrorCode.MALFORMED, "Snapshot.bodies repeats a player")
        previous = [] if history is None else history.previous(pid, encoding, nb, c)
        frame = snap.decode_avatar(as_bytes(entry[3], where), nb, mode, encoding, previous, c)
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
        pos = from_bin(raw_props.get("positions"), "Snapshot.props.positions", "<f4", 3 * k)
        quat = from_bin(raw_props.get("quaternions"), "Snapshot.props.quaternions", "<f4", 4 * k)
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
        ids = as_bytes(raw_contacts.get("player_id"), "Snapshot.contacts.player_id")
        k = len(ids) // 2
        if k > MAX_CONTACTS:
            raise ProtocolError(ErrorCode.TOO_LARGE, f"Snapshot has {k} contacts")
        cols = {
            name: from_bin(raw_contacts.get(name), f"Snapshot.contacts.{name}", dtype, count)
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
        coarse=coarse,
        echo=echo,
    )
    if history is None:
        return msg, None
    return msg, lambda: history.commit(encoding, msg.full, frames, tuple(msg.left))
