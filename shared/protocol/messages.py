"""The wire protocol's messages: one frozen dataclass per message type.

Constructors validate every field (type, shape, finiteness, range) and raise
ProtocolError, so a message that exists is a message that may be sent. Arrays are kept
as read-only float64 copies. Units are SI: seconds, metres, radians, newtons.
docs/protocol.md describes each message on the wire.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Literal, NewType, TypeAlias

import numpy as np
import numpy.typing as npt

from pliant.shared.config import K_STIFF_MAX, K_STIFF_MIN, Method
from pliant.shared.errors import ProtocolError
from pliant.shared.protocol.checks import (
    check_array,
    check_bool,
    check_choice,
    check_float,
    check_hex_hash,
    check_int,
    check_json,
    check_opt_str,
    check_str,
    check_tuple,
    check_unit_quaternions,
)
from pliant.shared.protocol.codes import ErrorCode
from pliant.shared.protocol.snapshot_encoding import SnapshotEncoding, check_coarse
from pliant.shared.protocol.upstream_encoding import UpstreamEncoding

Array = npt.NDArray[np.float64]
Json: TypeAlias = "str | int | float | bool | list[Json] | dict[str, Json] | None"
PlayerId = NewType("PlayerId", int)
Mode = Literal["full", "thin", "spectator"]

PROTOCOL_VERSION = 3
MODES: tuple[Mode, ...] = ("full", "thin", "spectator")
METHODS: tuple[str, ...] = tuple(m.value for m in Method)  # on the wire: the values

MAX_NAME = 32  # player_name, characters
MAX_TEXT = 1024  # messages and reasons, characters
MAX_ID = 64  # resume_id, codes, joint and prop names, characters
MAX_TOKEN = 1024
MAX_MJCF = 200_000
MAX_DOF = 256  # nq, nv, per-DoF arrays
MAX_RECORDS = 64  # records per Upstream batch (128 ms at 500 Hz)
MAX_BODIES = 64  # bodies per avatar
MAX_AVATARS = 64  # avatars per snapshot
MAX_PROPS = 256
MAX_CONTACTS = 1024
MAX_PLAYER_ID = 65535
MAX_STEP = 2**53  # step and tick counters


class _ArrayEquality:
    """Field-by-field equality for dataclasses that hold numpy arrays."""

    def __eq__(self, other: object) -> bool:
        if type(other) is not type(self):
            return NotImplemented
        names = getattr(self, "__dataclass_fields__")  # noqa: B009
        return all(_equal(getattr(self, n), getattr(other, n)) for n in names)

    __hash__ = None  # type: ignore[assignment]


def _equal(a: Any, b: Any) -> bool:
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        return (
            isinstance(a, np.ndarray)
            and isinstance(b, np.ndarray)
            and a.shape == b.shape
            and bool(np.array_equal(a, b))
        )
    if isinstance(a, Mapping) and isinstance(b, Mapping):
        return a.keys() == b.keys() and all(_equal(a[k], b[k]) for k in a)
    if isinstance(a, tuple | list) and isinstance(b, tuple | list):
        return len(a) == len(b) and all(_equal(x, y) for x, y in zip(a, b, strict=True))
    return bool(a == b)


def _set(obj: object, name: str, value: object) -> None:
    object.__setattr__(obj, name, value)


@dataclass(frozen=True)
class Hello:
    """Client -> server, first message. Exactly one of `avatar` (a description the server
    builds the model from) and `avatar_hash` (SHA-256 of a description it already has)."""

    player_name: str  # 1..32 characters, no control characters
    avatar: Mapping[str, Json] | None = None
    avatar_hash: str | None = None  # 64 lowercase hex digits
    token: str | None = None
    mode: Mode = "full"  # full: sends torques; thin: the server tracks; spectator: watches
    method: Method = Method.PLIANT  # a str of METHODS is taken too (the decoder passes one)
    resume_id: str | None = None  # from an earlier Welcome, to take one's avatar back
    protocol_version: int = PROTOCOL_VERSION

    def __post_init__(self) -> None:
        check_int(self.protocol_version, "Hello.protocol_version", 0, 2**31)
        check_str(self.player_name, "Hello.player_name", 1, MAX_NAME, printable=True)
        check_choice(self.mode, "Hello.mode", MODES)
        if self.mode == "spectator":
            if self.avatar is not None or self.avatar_hash is not None:
                raise ProtocolError(ErrorCode.MALFORMED, "a spectator's Hello has no avatar")
        elif (self.avatar is None) == (self.avatar_hash is None):
            raise ProtocolError(
                ErrorCode.MALFORMED, "Hello needs exactly one of avatar and avatar_hash"
            )
        if self.avatar is not None:
            if not isinstance(self.avatar, Mapping):
                raise ProtocolError(ErrorCode.BAD_TYPE, "Hello.avatar must be a map")
            check_json(self.avatar, "Hello.avatar")
        if self.avatar_hash is not None:
            check_hex_hash(self.avatar_hash, "Hello.avatar_hash")
        check_opt_str(self.token, "Hello.token", 0, MAX_TOKEN)
        if type(self.method) is not Method:  # the wire's string
            _set(self, "method", Method(check_choice(self.method, "Hello.method", METHODS)))
        check_opt_str(self.resume_id, "Hello.resume_id", 1, MAX_ID)


@dataclass(frozen=True, eq=False)
class Welcome(_ArrayEquality):
    """Server -> client: the handshake succeeded; what the client needs to track."""

    player_id: PlayerId
    resume_id: str
    avatar_mjcf: str
    avatar_hash: str
    timestep: float  # [s] of the main simulation
    gains: Mapping[str, Array]  # e.g. {"kp": (nv,), "kv": (nv,)} of the main simulation
    joint_names: Sequence[str]
    server_step: int  # the main simulation's step now
    server_time: float  # [s] the main simulation's time now
    snapshot_rate: float  # [Hz]
    torque_limits: Array  # (nv,) [N m]

    def __post_init__(self) -> None:
        check_int(self.player_id, "Welcome.player_id", 0, MAX_PLAYER_ID)
        check_str(self.resume_id, "Welcome.resume_id", 1, MAX_ID)
        check_str(self.avatar_mjcf, "Welcome.avatar_mjcf", 0, MAX_MJCF)
        check_hex_hash(self.avatar_hash, "Welcome.avatar_hash")
        check_float(self.timestep, "Welcome.timestep", 1e-5, 0.1)
        if not isinstance(self.gains, Mapping):
            raise ProtocolError(ErrorCode.BAD_TYPE, "Welcome.gains must be a map")
        gains = {}
        for name, values in self.gains.items():
            check_str(name, "Welcome.gains key", 1, MAX_ID)
            gains[name] = check_array(values, f"Welcome.gains.{name}", (None,), 0.0)
            if gains[name].size > MAX_DOF:
                raise ProtocolError(ErrorCode.TOO_LARGE, f"Welcome.gains.{name} is too long")
        _set(self, "gains", gains)
        names = check_tuple(self.joint_names, "Welcome.joint_names", MAX_DOF)
        for i, name in enumerate(names):
            check_str(name, f"Welcome.joint_names[{i}]", 1, MAX_ID)
        _set(self, "joint_names", names)
        check_int(self.server_step, "Welcome.server_step", 0, MAX_STEP)
        check_float(self.server_time, "Welcome.server_time", 0.0)
        check_float(self.snapshot_rate, "Welcome.snapshot_rate", 0.1, 1000.0)
        limits = check_array(self.torque_limits, "Welcome.torque_limits", (None,), 0.0)
        if limits.size > MAX_DOF:
            raise ProtocolError(ErrorCode.TOO_LARGE, "Welcome.torque_limits is too long")
        _set(self, "torque_limits", limits)


@dataclass(frozen=True)
class Refuse:
    """Server -> client: the handshake failed; the server closes the connection."""

    code: str  # ErrorCode: version_mismatch, bad_token, room_full, bad_avatar, ...
    message: str = ""

    def __post_init__(self) -> None:
        _set(self, "code", str(check_str(self.code, "Refuse.code", 1, MAX_ID)))
        check_str(self.message, "Refuse.message", 0, MAX_TEXT)


def check_upstream_counts(n: int, nq: int, nv: int) -> None:
    """n records of nq targets and nv torques (0: none) are within the protocol's limits."""
    if n > MAX_RECORDS:
        raise ProtocolError(ErrorCode.TOO_LARGE, f"Upstream has {n} records, max {MAX_RECORDS}")
    if n == 0:
        raise ProtocolError(ErrorCode.BAD_SHAPE, "Upstream has no records")
    if not 1 <= nq <= MAX_DOF:
        raise ProtocolError(ErrorCode.BAD_SHAPE, f"Upstream: nq={nq} outside 1..{MAX_DOF}")
    if not 0 <= nv <= MAX_DOF:
        raise ProtocolError(ErrorCode.BAD_SHAPE, f"Upstream: nv={nv} outside 0..{MAX_DOF}")


def check_upstream_k_stiff(k_stiff: Array) -> None:
    """Every k_stiff (n,) in [K_STIFF_MIN, K_STIFF_MAX]: where the server's k_stiff is
    checked, once (the jitter buffer's records carry it on as a KStiff)."""
    if float(k_stiff.min()) < K_STIFF_MIN or float(k_stiff.max()) > K_STIFF_MAX:
        raise ProtocolError(
            ErrorCode.OUT_OF_RANGE,
            f"Upstream.k_stiff has values outside [{K_STIFF_MIN}, {K_STIFF_MAX}]",
        )


@dataclass(frozen=True, eq=False)
class Upstream(_ArrayEquality):
    """Client -> server: n consecutive records of the client's tracking simulation."""

    first_step: int  # the client's tracking step index of record 0
    targets: Array  # (n, nq) joint targets [rad or m]
    k_stiff: Array  # (n,) stiffness factor in [K_STIFF_MIN, K_STIFF_MAX]
    torques: Array | None = None  # (n, nv) tracking torques [N m]; None in thin mode
    target_velocities: Array | None = None  # (n, nq) [rad/s or m/s]
    encoding: UpstreamEncoding = field(default_factory=UpstreamEncoding)

    def __post_init__(self) -> None:
        """Checks an Upstream built from any arrays (a client's own); `decoded` is the
        decoder's constructor, which has checked the counts itself."""
        check_int(self.first_step, "Upstream.first_step", 0, MAX_STEP)
        targets = check_array(self.targets, "Upstream.targets", (None, None))
        n, nq = targets.shape
        torques = None
        if self.torques is not None:
            torques = check_array(self.torques, "Upstream.torques", (None, None))
        check_upstream_counts(n, nq, 0 if torques is None else torques.shape[1])
        if torques is not None and torques.shape[0] != n:
            raise ProtocolError(
                ErrorCode.BAD_SHAPE, f"Upstream.torques has {torques.shape[0]} rows, not {n}"
            )
        _set(self, "targets", targets)
        _set(self, "k_stiff", check_array(self.k_stiff, "Upstream.k_stiff", (n,)))
        _set(self, "torques", torques)
        if self.target_velocities is not None:
            velocities = check_array(self.target_velocities, "Upstream.target_velocities", (n, nq))
            _set(self, "target_velocities", velocities)
        if not isinstance(self.encoding, UpstreamEncoding):
            raise ProtocolError(ErrorCode.BAD_TYPE, "Upstream.encoding must be an UpstreamEncoding")
        self.encoding.check_widths(
            nq, 0 if torques is None else torques.shape[1], self.target_velocities is not None
        )
        check_upstream_k_stiff(self.k_stiff)

    @classmethod
    def decoded(
        cls,
        first_step: int,
        targets: Array,
        k_stiff: Array,
        torques: Array | None,
        target_velocities: Array | None,
        encoding: UpstreamEncoding,
    ) -> Upstream:
        """The decoder's Upstream: it checked first_step and the counts
        (`check_upstream_counts`) and unpacked arrays of those shapes, float64 on the
        fixed-point grid (finite by construction); what is left to check is k_stiff's
        range. The arrays become read-only."""
        check_upstream_k_stiff(k_stiff)
        obj = object.__new__(cls)
        for name, value in (
            ("targets", targets),
            ("k_stiff", k_stiff),
            ("torques", torques),
            ("target_velocities", target_velocities),
        ):
            if value is not None:
                value.flags.writeable = False
            _set(obj, name, value)
        _set(obj, "first_step", first_step)
        _set(obj, "encoding", encoding)
        return obj

    @property
    def n(self) -> int:
        return int(self.targets.shape[0])


@dataclass(frozen=True, eq=False)
class AvatarBodies(_ArrayEquality):
    """One avatar's bodies in a snapshot, in the avatar model's body order (root first)."""

    player_id: PlayerId
    positions: Array  # (nb, 3) [m] world frame
    quaternions: Array  # (nb, 4) (w, x, y, z), unit to within the quantisation step

    def __post_init__(self) -> None:
        check_int(self.player_id, "AvatarBodies.player_id", 0, MAX_PLAYER_ID)
        pos = check_array(self.positions, "AvatarBodies.positions", (None, 3))
        nb = pos.shape[0]
        if not 1 <= nb <= MAX_BODIES:
            raise ProtocolError(ErrorCode.BAD_SHAPE, f"AvatarBodies has {nb} bodies")
        quat = check_array(self.quaternions, "AvatarBodies.quaternions", (nb, 4))
        check_unit_quaternions(quat, "AvatarBodies.quaternions")
        _set(self, "positions", pos)
        _set(self, "quaternions", quat)

    @classmethod
    def of_simulation(
        cls, player_id: PlayerId, positions: Array, quaternions: Array
    ) -> AvatarBodies:
        """From a simulation's own state, without the value checks (as pydantic's
        model_construct): the server's snapshots hold MuJoCo's poses, finite and unit
        by construction, and checking them cost 20 us an avatar on the room's tick
        thread. positions: float64 (nb, 3), quaternions: float64 (nb, 4), both the
        caller's own copies (they become read-only)."""
        nb = positions.shape[0]
        if positions.shape != (nb, 3) or quaternions.shape != (nb, 4) or not 1 <= nb <= MAX_BODIES:
            raise ProtocolError(ErrorCode.BAD_SHAPE, f"AvatarBodies: shapes {positions.shape}")
        if positions.dtype != np.float64 or quaternions.dtype != np.float64:
            raise ProtocolError(ErrorCode.BAD_TYPE, "AvatarBodies: arrays must be float64")
        positions.flags.writeable = False
        quaternions.flags.writeable = False
        obj = object.__new__(cls)
        _set(obj, "player_id", player_id)
        _set(obj, "positions", positions)
        _set(obj, "quaternions", quaternions)
        return obj


@dataclass(frozen=True, eq=False)
class PropPose(_ArrayEquality):
    name: str
    position: Array  # (3,) [m]
    quaternion: Array  # (4,) (w, x, y, z)

    def __post_init__(self) -> None:
        check_str(self.name, "PropPose.name", 1, MAX_ID)
        _set(self, "position", check_array(self.position, "PropPose.position", (3,)))
        quat = check_array(self.quaternion, "PropPose.quaternion", (4,))
        check_unit_quaternions(quat, "PropPose.quaternion")
        _set(self, "quaternion", quat)


@dataclass(frozen=True)
class ContactEvent:
    """A contact on a player's body this tick, e.g. for haptics."""

    player_id: PlayerId
    body: int  # index into that player's AvatarBodies
    force: float  # [N] magnitude of the contact force
    position: tuple[float, float, float]  # [m] world frame

    def __post_init__(self) -> None:
        check_int(self.player_id, "ContactEvent.player_id", 0, MAX_PLAYER_ID)
        check_int(self.body, "ContactEvent.body", 0, MAX_BODIES - 1)
        check_float(self.force, "ContactEvent.force", 0.0, 1e9)
        _set(self, "force", float(self.force))
        pos = self.position
        if not (  # three finite Python floats (what the server builds): checked without numpy
            type(pos) is tuple
            and len(pos) == 3
            and all(type(v) is float and math.isfinite(v) for v in pos)
        ):
            arr = check_array(pos, "ContactEvent.position", (3,))
            _set(self, "position", (float(arr[0]), float(arr[1]), float(arr[2])))

    @classmethod
    def of_simulation(
        cls, player_id: int, body: int, force: float, position: tuple[float, float, float]
    ) -> ContactEvent:
        """From the server's own contact arrays, without the value checks (as
        `AvatarBodies.of_simulation`): Python ints and finite floats by construction
        (`server/snapshot.py`); checking them was a third of a crowd's snapshot build."""
        obj = object.__new__(cls)
        _set(obj, "player_id", PlayerId(player_id))
        _set(obj, "body", body)
        _set(obj, "force", force)
        _set(obj, "position", position)
        return obj


@dataclass(frozen=True, eq=False)
class Snapshot(_ArrayEquality):
    """Server -> client: the room's state at one main-simulation tick."""

    tick: int
    server_time: float  # [s]
    bodies: Sequence[AvatarBodies] = ()
    props: Sequence[PropPose] = ()
    contacts: Sequence[ContactEvent] = ()
    full: bool = False  # every avatar key-coded (see docs): what a (re)joining client gets
    joined: Sequence[PlayerId] = ()
    left: Sequence[PlayerId] = ()
    encoding: SnapshotEncoding = field(default_factory=SnapshotEncoding)
    # per avatar of `bodies`, how much coarser it is sent (docs/protocol.md 4.3.1): 0
    # (the encoding's steps) .. 3 (8 times coarser); () when all are 0
    coarse: Sequence[int] = ()
    # the client step of the record last played into the receiving player's own avatar
    # at or before `tick` (its input echoed: latency = arrival - when that step was made);
    # None for a spectator and before the player's first record played
    echo: int | None = None

    def __post_init__(self) -> None:
        check_int(self.tick, "Snapshot.tick", 0, MAX_STEP)
        check_float(self.server_time, "Snapshot.server_time", 0.0)
        if self.echo is not None:
            check_int(self.echo, "Snapshot.echo", 0, MAX_STEP)
        check_bool(self.full, "Snapshot.full")
        for name, kind, most in (
            ("bodies", AvatarBodies, MAX_AVATARS),
            ("props", PropPose, MAX_PROPS),
            ("contacts", ContactEvent, MAX_CONTACTS),
        ):
            items = check_tuple(getattr(self, name), f"Snapshot.{name}", most)
            if not all(isinstance(item, kind) for item in items):
                raise ProtocolError(ErrorCode.BAD_TYPE, f"Snapshot.{name} holds a wrong type")
            _set(self, name, items)
        ids = [b.player_id for b in self.bodies]
        if len(set(ids)) != len(ids):
            raise ProtocolError(ErrorCode.MALFORMED, "Snapshot.bodies repeats a player")
        names = [p.name for p in self.props]
        if len(set(names)) != len(names):
            raise ProtocolError(ErrorCode.MALFORMED, "Snapshot.props repeats a name")
        for name in ("joined", "left"):
            items = check_tuple(getattr(self, name), f"Snapshot.{name}", MAX_AVATARS)
            for i, pid in enumerate(items):
                check_int(pid, f"Snapshot.{name}[{i}]", 0, MAX_PLAYER_ID)
            _set(self, name, items)
        if not isinstance(self.encoding, SnapshotEncoding):
            raise ProtocolError(ErrorCode.BAD_TYPE, "Snapshot.encoding must be a SnapshotEncoding")
        coarse = check_tuple(self.coarse, "Snapshot.coarse", MAX_AVATARS)
        if coarse and len(coarse) != len(self.bodies):
            raise ProtocolError(
                ErrorCode.BAD_SHAPE,
                f"Snapshot.coarse has {len(coarse)} values for {len(self.bodies)} avatars",
            )
        for i, c in enumerate(coarse):
            check_coarse(c, f"Snapshot.coarse[{i}]")
        _set(self, "coarse", coarse if any(coarse) else ())


@dataclass(frozen=True)
class Ping:
    """Client -> server; answered by a Pong at once."""

    client_time: float  # [s] the client's clock when sent

    def __post_init__(self) -> None:
        check_float(self.client_time, "Ping.client_time")


@dataclass(frozen=True)
class Pong:
    """Server -> client. RTT = now - client_time; offset ~ server_time + RTT/2 - now."""

    client_time: float  # [s] echoed from the Ping
    server_time: float  # [s] the main simulation's time when answered

    def __post_init__(self) -> None:
        check_float(self.client_time, "Pong.client_time")
        check_float(self.server_time, "Pong.server_time")


@dataclass(frozen=True)
class Error:
    """Server -> client: the client sent something invalid (the connection stays open)."""

    code: str  # an ErrorCode
    message: str = ""

    def __post_init__(self) -> None:
        _set(self, "code", str(check_str(self.code, "Error.code", 1, MAX_ID)))
        check_str(self.message, "Error.message", 0, MAX_TEXT)


@dataclass(frozen=True)
class Bye:
    """Either way: the sender closes the connection."""

    reason: str = ""

    def __post_init__(self) -> None:
        check_str(self.reason, "Bye.reason", 0, MAX_TEXT)


Message: TypeAlias = Hello | Welcome | Refuse | Upstream | Snapshot | Ping | Pong | Error | Bye

MESSAGE_TYPES: dict[str, type[Message]] = {
    cls.__name__: cls
    for cls in (Hello, Welcome, Refuse, Upstream, Snapshot, Ping, Pong, Error, Bye)
}
CLIENT_TO_SERVER: tuple[type[Message], ...] = (Hello, Upstream, Ping, Bye)
SERVER_TO_CLIENT: tuple[type[Message], ...] = (Welcome, Refuse, Snapshot, Pong, Error, Bye)
