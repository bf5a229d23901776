"""The compact encoding of the avatars in a Snapshot: fixed point, predicted from the
previous snapshots of the same stream, Rice-coded.

Each avatar's bodies are quantised to integers (positions to 2^-position_bits m,
quaternion components to 2^-quaternion_bits) and coded as residuals against a
prediction:

- mode 0, key: the root (body 0) position against 0, every other position against the
  root's, every quaternion against 0. Needs no history.
- mode 1: everything against the same player's previous frame in this stream.
- mode 2: everything against the linear extrapolation 2 f[-1] - f[-2] of the previous two.
- mode 3: everything against the quadratic extrapolation 3 f[-1] - 3 f[-2] + f[-3].

The encoder picks the delta mode per avatar and frame (`encode_avatar`); the decoder
follows the one sent.

Both ends keep the last three quantised frames of each player (`SnapshotHistory`), so they
predict exactly alike. The residuals are zigzagged and Rice-coded in three groups: root
position (3), other positions (3 (nb - 1)), quaternions (4 nb); a body whose position (or
quaternion) residuals are all zero is left out behind a mask when that is shorter
(`masked`: a resting avatar costs a few bytes).

An avatar may be sent `coarse` (1..MAX_COARSE): with position_bits - coarse and
quaternion_bits - coarse, 2^coarse times coarser, for a viewer far from it (the server
picks it, `pliant.server.interest`). Its frames then live on that coarser grid, and a
delta needs previous frames of the same coarseness.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from pliant.shared.errors import ProtocolError
from pliant.shared.protocol import masked, rice
from pliant.shared.protocol.codes import ErrorCode
from pliant.shared.protocol.upstream_encoding import MAX_FIXED, quantise

Array = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]

KEY, DELTA1, DELTA2, DELTA3 = 0, 1, 2, 3
MAX_MODE = DELTA3
MAX_COARSE = 3
"""The coarsest an avatar is sent: 2^3 times the encoding's steps (7.8 mm positions at
the default 10 bits)."""


@dataclass(frozen=True)
class SnapshotEncoding:
    """Quantisation steps of avatar bodies in snapshots.

    Defaults: positions 2^-10 m (0.98 mm; max error 0.49 mm per coordinate),
    quaternion components 2^-11 (max error 2.4e-4 each, about 0.03 degrees).
    """

    position_bits: int = 10
    quaternion_bits: int = 11

    def __post_init__(self) -> None:
        for name, lo, hi in (("position_bits", 4, 16), ("quaternion_bits", 8, 15)):
            value = getattr(self, name)
            if type(value) is not int:
                raise ProtocolError(ErrorCode.BAD_TYPE, f"SnapshotEncoding.{name} must be an int")
            if not lo <= value <= hi:
                raise ProtocolError(
                    ErrorCode.OUT_OF_RANGE, f"SnapshotEncoding.{name}={value} outside {lo}..{hi}"
                )

    def as_wire(self) -> list[int]:
        return [self.position_bits, self.quaternion_bits]


@dataclass(frozen=True, eq=False)
class Frame:
    """One avatar's quantised state in a stream; `values` its (7 nb,) integers as coded
    (positions row-major, then quaternions), `key` its content as bytes."""

    positions: IntArray  # (nb, 3)
    quaternions: IntArray  # (nb, 4)
    coarse: int = 0  # the grid: 2^-(bits - coarse)
    values: IntArray = field(init=False, repr=False)
    key: bytes = field(init=False)

    def __post_init__(self) -> None:
        values = np.concatenate([self.positions.ravel(), self.quaternions.ravel()])
        object.__setattr__(self, "values", values)
        object.__setattr__(self, "key", bytes([self.coarse]) + values.tobytes())

    @classmethod
    def of_values(cls, values: IntArray, nb: int, coarse: int, raw: bytes) -> Frame:
        """The frame whose `values` (7 nb,) are these (int64, C-contiguous; kept, not
        copied), `raw` their bytes: without the copies of __init__ (snapshot_batch)."""
        frame = cls.__new__(cls)
        for name, value in (
            ("positions", values[: 3 * nb].reshape(nb, 3)),
            ("quaternions", values[3 * nb :].reshape(nb, 4)),
            ("coarse", coarse),
            ("values", values),
            ("key", bytes([coarse]) + raw),
        ):
            object.__setattr__(frame, name, value)
        return frame


class SnapshotHistory:
    """The last three quantised frames of each player, as one end of a snapshot stream holds
    them. The server keeps one per connection, the client one for its connection.

    Two histories with equal `signature()` hold the same frames, so one encoding of a
    snapshot serves both (`assign` then makes the second a copy of the first): after three
    snapshots a late joiner's history usually matches everyone else's."""

    def __init__(self) -> None:
        self._encoding: SnapshotEncoding | None = None
        self._frames: dict[int, list[Frame]] = {}

    def previous(
        self, player_id: int, encoding: SnapshotEncoding, nb: int, coarse: int = 0
    ) -> list[Frame]:
        """The frames a delta may use: 0 to 3, oldest first."""
        if encoding is not self._encoding and encoding != self._encoding:
            return []
        frames = self._frames.get(player_id, [])
        if frames and (frames[-1].positions.shape[0] != nb or frames[-1].coarse != coarse):
            return []
        return frames

    def commit(
        self,
        encoding: SnapshotEncoding,
        full: bool,
        frames: dict[int, Frame],
        left: tuple[int, ...],
    ) -> None:
        """Record the frames of one snapshot (after it was encoded or decoded whole)."""
        if full or encoding != self._encoding:
            self._frames = {}
            self._encoding = encoding
        for player_id, frame in frames.items():
            old = self._frames.get(player_id, [])
            if old and (
                old[-1].positions.shape != frame.positions.shape or old[-1].coarse != frame.coarse
            ):
                old = []
            self._frames[player_id] = [*old[-(MAX_MODE - 1) :], frame]
        for player_id in left:
            self._frames.pop(player_id, None)

    def players(self) -> list[int]:
        return sorted(self._frames)

    def signature(self) -> tuple[object, ...]:
        frames = tuple((pid, tuple(f.key for f in fs)) for pid, fs in sorted(self._frames.items()))
        return (self._encoding, frames)

    def assign(self, other: SnapshotHistory) -> None:
        """Become a copy of `other` (frames are immutable and shared)."""
        self._encoding = other._encoding
        self._frames = {pid: list(fs) for pid, fs in other._frames.items()}


@functools.cache
def _groups(nb: int) -> tuple[int, ...]:
    return (3, 3 * (nb - 1), 4 * nb)


@functools.cache
def _units(nb: int) -> IntArray:
    """The unit of each value for the mask (`masked`): each body's position, then each
    body's quaternion (2 nb units). Cached per nb, read-only."""
    body = np.arange(nb, dtype=np.int64)
    units = np.concatenate([np.repeat(body, 3), nb + np.repeat(body, 4)])
    units.flags.writeable = False
    return units


def _prediction(previous: list[Frame], mode: int, nb: int) -> IntArray:
    """The (7 nb,) prediction of `mode` from the last frames (previous[-1] the newest);
    KEY: zeros (the root offset of the other positions is the caller's)."""
    if mode == KEY:
        return np.zeros(7 * nb, np.int64)
    k = min(len(previous), MAX_MODE)
    history = np.stack([f.values for f in previous[::-1][:k]])  # (k, 7 nb), newest first
    pred: IntArray = _WEIGHTS[mode - 1, :k] @ history
    return pred


_WEIGHTS = np.array([[1, 0, 0], [2, -1, 0], [3, -3, 1]], dtype=np.int64)
"""Row mode - 1: the weights of f[-1], f[-2], f[-3] in the extrapolation of order
mode - 1 (constant, linear, quadratic)."""
_WILD = 1 << 25
"""A residual this large is a wild extrapolation: beyond Rice's range."""


def check_coarse(coarse: object, field: str) -> int:
    if type(coarse) is not int:
        raise ProtocolError(ErrorCode.BAD_TYPE, f"{field} must be an int")
    if not 0 <= coarse <= MAX_COARSE:
        raise ProtocolError(ErrorCode.OUT_OF_RANGE, f"{field}={coarse} outside 0..{MAX_COARSE}")
    return coarse


def encode_avatar(
    positions: Array,
    quaternions: Array,
    encoding: SnapshotEncoding,
    previous: list[Frame],
    coarse: int = 0,
) -> tuple[int, bytes, Frame]:
    """-> (mode, payload, the frame as the decoder will reconstruct it). `previous` must
    be frames of the same coarseness (`SnapshotHistory.previous`).

    With history, the delta mode is the one whose residuals have the smallest sum of
    magnitudes (the lowest on a tie): a smooth motion codes best against the quadratic
    extrapolation, a jerky or coarse one against a lower order. A mode with a residual
    of 2^25 or more is never picked; when every one has, the frame is a key frame."""
    nb = positions.shape[0]
    p = quantise(positions, encoding.position_bits - coarse, "Snapshot.bodies.positions")
    quat = np.array(quaternions, dtype=np.float64)
    # the sign nearer the stream's last frame (a key frame: w >= 0)
    flip = (quat * previous[-1].quaternions).sum(axis=1) < 0 if previous else quat[:, 0] < 0
    quat[flip] *= -1.0
    q = quantise(quat, encoding.quaternion_bits - coarse, "Snapshot.bodies.quaternions")
    frame = Frame(p, q, coarse)
    mode, residual = KEY, None
    if previous:  # every delta mode the history allows, at once: (k, 7 nb) residuals
        k = min(len(previous), MAX_MODE)
        history = np.stack([f.values for f in previous[::-1][:k]])  # newest first
        candidates = frame.values - _WEIGHTS[:k, :k] @ history
        size = np.abs(candidates)
        cost = np.where(size.max(axis=1) < _WILD, size.sum(axis=1), -1)
        if (cost >= 0).any():  # the cheapest, the lowest mode on a tie
            best = int(np.argmin(np.where(cost >= 0, cost, np.iinfo(np.int64).max)))
            mode, residual = best + 1, candidates[best]
    if residual is None:  # no history, or every extrapolation wild: a key frame
        residual = frame.values.copy()
        residual[3 : 3 * nb] -= np.tile(p[0], nb - 1)
    payload = masked.encode(rice.zigzag(residual), _groups(nb), _units(nb), 2 * nb)
    return mode, payload, frame


def decode_avatar(
    payload: bytes,
    nb: int,
    mode: int,
    encoding: SnapshotEncoding,
    previous: list[Frame],
    coarse: int = 0,
) -> Frame:
    """Inverse of `encode_avatar`; `previous` must hold at least `mode` frames."""
    if len(previous) < mode:
        raise ProtocolError(
            ErrorCode.MALFORMED, f"Snapshot.bodies: mode {mode} delta without a previous frame"
        )
    coded = masked.decode(payload, _groups(nb), _units(nb), 2 * nb, "Snapshot.bodies")
    values = _prediction(previous, mode, nb) + rice.unzigzag(coded)
    p = values[: 3 * nb].reshape(nb, 3)
    if mode == KEY:
        p[1:] += p[0]
    q = values[3 * nb :].reshape(nb, 4)
    if int(np.abs(p).max()) >= MAX_FIXED:
        raise ProtocolError(ErrorCode.OUT_OF_RANGE, "Snapshot.bodies: position out of range")
    if int(np.abs(q).max()) > 2 << (encoding.quaternion_bits - coarse):
        raise ProtocolError(ErrorCode.OUT_OF_RANGE, "Snapshot.bodies: quaternion out of range")
    return Frame(p, q, coarse)


def frame_to_float(frame: Frame, encoding: SnapshotEncoding) -> tuple[Array, Array]:
    """-> (positions (nb, 3) [m], quaternions (nb, 4)), on the quantisation grid."""
    pb, qb = encoding.position_bits - frame.coarse, encoding.quaternion_bits - frame.coarse
    pos: Array = frame.positions.astype(np.float64) / float(1 << pb)
    quat: Array = frame.quaternions.astype(np.float64) / float(1 << qb)
    return pos, quat
