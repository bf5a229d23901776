"""The handshake's fields on the wire: Hello and Welcome (docs/protocol.md, section 2);
the Welcome's arrays are little-endian float64."""

from __future__ import annotations

from typing import Any

from pliant.shared.errors import ProtocolError
from pliant.shared.protocol.codes import ErrorCode
from pliant.shared.protocol.messages import (
    Hello,
    Welcome,
)
from pliant.shared.protocol.wire_fields import (
    Commit,
    Decoded,
    Fields,
    Wire,
    as_bytes,
    from_bin,
    put_optional,
    to_bin,
)


def encode_hello(m: Any, w: Wire, _: Any) -> Commit:
    w["protocol_version"] = m.protocol_version
    w["player_name"] = m.player_name
    put_optional(w, "avatar", None if m.avatar is None else dict(m.avatar))
    put_optional(w, "avatar_hash", m.avatar_hash)
    put_optional(w, "token", m.token)
    w["mode"] = m.mode
    w["method"] = m.method
    put_optional(w, "resume_id", m.resume_id)
    return None


def encode_welcome(m: Any, w: Wire, _: Any) -> Commit:
    w["player_id"] = m.player_id
    w["resume_id"] = m.resume_id
    w["avatar_mjcf"] = m.avatar_mjcf
    w["avatar_hash"] = m.avatar_hash
    w["timestep"] = m.timestep
    w["gains"] = {name: to_bin(values, "<f8") for name, values in m.gains.items()}
    w["joint_names"] = list(m.joint_names)
    w["server_step"] = m.server_step
    w["server_time"] = float(m.server_time)
    w["snapshot_rate"] = float(m.snapshot_rate)
    w["torque_limits"] = to_bin(m.torque_limits, "<f8")
    return None


def decode_hello(f: Fields, _: Any) -> Decoded:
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


def decode_welcome(f: Fields, _: Any) -> Decoded:
    raw_gains = f.get("gains")
    if not isinstance(raw_gains, dict):
        raise ProtocolError(ErrorCode.BAD_TYPE, "Welcome.gains must be a map")
    gains = {}
    for name, value in raw_gains.items():
        data = as_bytes(value, f"Welcome.gains.{name}")
        gains[name] = from_bin(data, f"Welcome.gains.{name}", "<f8", len(data) // 8)
    limits = as_bytes(f.get("torque_limits"), "Welcome.torque_limits")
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
        torque_limits=from_bin(limits, "Welcome.torque_limits", "<f8", len(limits) // 8),
    )
    return msg, None
