"""The recording file format: a room's snapshot stream, append-only, in checksummed chunks.

A file is the magic line `MAGIC` followed by chunks, each

    b"PLCK" | payload length (u32, little-endian) | CRC-32 of the payload (u32) | payload

where the payload is one msgpack map with a `kind`:
- "meta": the room (name, scene, timestep [s], snapshot_rate [Hz], started: Unix time [s]);
- "players": avatars that appeared, by player id: name, avatar description (the Hello's
  form, `AvatarDescription.to_dict`), placement (x [m], y [m], yaw [rad]), body names in
  snapshot order;
- "frames": consecutive snapshots: tick, server time [s], every avatar's body poses
  (float32 positions (nb, 3) [m] and quaternions (nb, 4) (w, x, y, z), world frame) and
  every free prop's pose.

The writer appends a chunk at least once a second and never rewrites one, so a process
killed mid-write leaves at most one torn chunk at the end: `parse_recording` detects it
(short, or a checksum that does not match) and reports it in `Recording.warnings` instead
of failing. Everything here is pure (bytes in, bytes out); the server's writer and the
client's exporter do the I/O.
"""

from __future__ import annotations

import struct
import zlib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import msgpack
import numpy as np
import numpy.typing as npt

from pliant.shared.errors import PliantError

Array = npt.NDArray[np.float64]

MAGIC = b"PLIANT-RECORDING 1\n"
CHUNK_TAG = b"PLCK"
_HEADER = struct.Struct("<4sII")  # tag, payload length, CRC-32
MAX_CHUNK = 64 * 2**20  # [bytes] a payload longer than this is taken for corruption


class RecordingError(PliantError):
    """A file that is not a recording at all (a torn or corrupt chunk is only a warning)."""


@dataclass(frozen=True)
class PlayerInfo:
    """An avatar as it appeared in the room (see the module docstring)."""

    player_id: int
    name: str
    avatar: Mapping[str, Any]  # AvatarDescription.to_dict()
    placement: tuple[float, float, float]  # x [m], y [m], yaw [rad]
    bodies: tuple[str, ...]


@dataclass(frozen=True, eq=False)
class Frame:
    """One snapshot: tick, time [s], bodies by player id (positions (nb, 3) [m], quaternions
    (nb, 4)), props by name (position (3,) [m], quaternion (4,))."""

    tick: int
    time: float
    bodies: Mapping[int, tuple[Array, Array]]
    props: Mapping[str, tuple[Array, Array]] = field(default_factory=dict)


@dataclass
class Recording:
    """A parsed file: meta, players by id, frames in order, and what was skipped."""

    meta: dict[str, Any]
    players: dict[int, PlayerInfo]
    frames: list[Frame]
    warnings: list[str]

    def player(self, who: str) -> PlayerInfo:
        """A player by name or by id (digits); RecordingError naming who is there otherwise."""
        for p in self.players.values():
            if p.name == who:
                return p
        if who.isdigit() and int(who) in self.players:
            return self.players[int(who)]
        there = ", ".join(f"{p.name} (id {p.player_id})" for p in self.players.values())
        raise RecordingError(f"no player {who!r} in this recording; it has: {there or 'nobody'}")


def chunk(payload: Mapping[str, Any]) -> bytes:
    """One chunk's bytes for a payload map."""
    body: bytes = msgpack.packb(payload, use_bin_type=True)
    return _HEADER.pack(CHUNK_TAG, len(body), zlib.crc32(body)) + body


def meta_chunk(
    room: str, scene: str, timestep: float, snapshot_rate: float, started: float
) -> bytes:
    return chunk(
        {
            "kind": "meta",
            "room": room,
            "scene": scene,
            "timestep": timestep,
            "snapshot_rate": snapshot_rate,
            "started": started,
        }
    )


def players_chunk(players: Sequence[PlayerInfo]) -> bytes:
    return chunk(
        {
            "kind": "players",
            "players": [
                {
                    "id": p.player_id,
                    "name": p.name,
                    "avatar": dict(p.avatar),
                    "placement": list(p.placement),
                    "bodies": list(p.bodies),
                }
                for p in players
            ],
        }
    )


def _f32(a: Array) -> bytes:
    return np.ascontiguousarray(a, dtype="<f4").tobytes()


def frames_chunk(frames: Sequence[Frame]) -> bytes:
    return chunk(
        {
            "kind": "frames",
            "frames": [
                {
                    "tick": f.tick,
                    "time": f.time,
                    "bodies": [[pid, _f32(p), _f32(q)] for pid, (p, q) in f.bodies.items()],
                    "props": [[n, _f32(p), _f32(q)] for n, (p, q) in f.props.items()],
                }
                for f in frames
            ],
        }
    )


def _arr(b: bytes, shape: tuple[int, ...]) -> Array:
    return np.frombuffer(b, dtype="<f4").astype(np.float64).reshape(shape)


def _frame(d: Mapping[str, Any]) -> Frame:
    bodies = {int(pid): (_arr(p, (-1, 3)), _arr(q, (-1, 4))) for pid, p, q in d["bodies"]}
    props = {str(n): (_arr(p, (3,)), _arr(q, (4,))) for n, p, q in d["props"]}
    return Frame(int(d["tick"]), float(d["time"]), bodies, props)


def _player(d: Mapping[str, Any]) -> PlayerInfo:
    x, y, yaw = (float(v) for v in d["placement"])
    return PlayerInfo(
        int(d["id"]), str(d["name"]), dict(d["avatar"]), (x, y, yaw), tuple(d["bodies"])
    )


def parse_recording(data: bytes, source: str = "<recording>") -> Recording:
    """Every intact chunk of a recording's bytes, in order.

    A torn or corrupt chunk ends the parse with a warning (in `Recording.warnings`): an
    append-only file can only be torn at its end. Raises RecordingError when the bytes do
    not start with `MAGIC` or hold no meta chunk."""
    if not data.startswith(MAGIC):
        raise RecordingError(f"{source}: not a Pliant recording (no {MAGIC.strip()!r} header)")
    pos = len(MAGIC)
    meta: dict[str, Any] | None = None
    players: dict[int, PlayerInfo] = {}
    frames: list[Frame] = []
    warnings: list[str] = []
    n = 0
    while pos < len(data):
        where = f"{source}: chunk {n} at byte {pos}"
        if len(data) - pos < _HEADER.size:
            warnings.append(f"{where}: torn header ({len(data) - pos} bytes), skipped")
            break
        tag, length, crc = _HEADER.unpack_from(data, pos)
        body = data[pos + _HEADER.size : pos + _HEADER.size + length]
        if tag != CHUNK_TAG or length > MAX_CHUNK:
            warnings.append(f"{where}: not a chunk header, the rest of the file is skipped")
            break
        if len(body) < length:
            warnings.append(f"{where}: torn ({len(body)} of {length} bytes), skipped")
            break
        if zlib.crc32(body) != crc:
            warnings.append(f"{where}: checksum mismatch, the rest of the file is skipped")
            break
        try:
            payload = msgpack.unpackb(body, raw=False, strict_map_key=False)
            kind = payload["kind"]
            if kind == "meta":
                meta = dict(payload)
            elif kind == "players":
                for p in payload["players"]:
                    info = _player(p)
                    players[info.player_id] = info
            elif kind == "frames":
                frames.extend(_frame(f) for f in payload["frames"])
            else:
                warnings.append(f"{where}: unknown kind {kind!r}, skipped")
        except (KeyError, TypeError, ValueError, msgpack.UnpackException) as e:
            warnings.append(f"{where}: unreadable payload ({e!r}), the rest is skipped")
            break
        pos += _HEADER.size + length
        n += 1
    if meta is None:
        raise RecordingError(f"{source}: no intact meta chunk (is the file empty?)")
    return Recording(meta, players, frames, warnings)
