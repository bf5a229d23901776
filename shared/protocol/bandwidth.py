"""Bytes against reconstruction error: encode a recorded signal the way a connection
would, decode it, and report both (for benchmarks that plot one against the other)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from pliant.shared.protocol import upstream_encoding as up
from pliant.shared.protocol.codec import decode, encode
from pliant.shared.protocol.messages import AvatarBodies, PlayerId, Snapshot, Upstream
from pliant.shared.protocol.snapshot_encoding import SnapshotEncoding, SnapshotHistory
from pliant.shared.protocol.snapshot_interest import NEAR_M, view
from pliant.shared.protocol.upstream_encoding import UpstreamEncoding, UpstreamHistory

Array = npt.NDArray[np.float64]


@dataclass(frozen=True)
class EncodingReport:
    frames: int  # frames encoded
    nbytes: int  # their total size, msgpack framing included
    duration: float  # [s] of signal
    max_error: dict[str, float] = field(default_factory=dict)  # per field, in its unit
    rms_error: dict[str, float] = field(default_factory=dict)

    @property
    def bytes_per_s(self) -> float:
        return self.nbytes / self.duration


def _errors(
    name: str, a: Array, b: Array, out_max: dict[str, float], out_rms: dict[str, float]
) -> None:
    d = np.abs(a - b)
    out_max[name] = float(d.max())
    out_rms[name] = float(np.sqrt(np.mean(d**2)))


def measure_array(
    x: Array, bits: int, order: int = 2, batch: int = 10, delta: bool = True
) -> tuple[int, float, float]:
    """x (T, k) coded in batches of `batch` rows -> (block bytes, max error, RMS error);
    `delta`: batches continue each other (as on a connection) or all start afresh."""
    total = 0
    out = np.empty_like(x, dtype=np.float64)
    tail = None
    for start in range(0, x.shape[0], batch):
        rows = np.asarray(x[start : start + batch], dtype=np.float64)
        data, new_tail = up.pack(rows, bits, order, "x", tail if delta else None)
        out[start : start + batch], _ = up.unpack(
            data, rows.shape[0], rows.shape[1], bits, order, "x", tail if delta else None
        )
        tail = new_tail
        total += len(data)
    d = np.abs(out - x)
    return total, float(d.max()), float(np.sqrt(np.mean(d**2)))


def measure_upstream(
    targets: Array,
    k_stiff: Array,
    torques: Array | None = None,
    *,
    timestep: float,
    batch: int = 10,
    encoding: UpstreamEncoding | None = None,
    target_velocities: Array | None = None,
    delta: bool = True,
) -> EncodingReport:
    """targets (T, nq), k_stiff (T,), torques (T, nv) or None, one row per client step of
    `timestep` [s], sent as Upstream frames of `batch` records."""
    encoding = encoding or UpstreamEncoding()
    sender = UpstreamHistory() if delta else None
    receiver = UpstreamHistory() if delta else None
    got: dict[str, list[Array]] = {"targets": [], "torques": [], "target_velocities": []}
    nbytes = frames = 0
    for start in range(0, targets.shape[0], batch):
        part = slice(start, start + batch)
        msg = Upstream(
            start,
            targets[part],
            k_stiff[part],
            None if torques is None else torques[part],
            None if target_velocities is None else target_velocities[part],
            encoding,
        )
        data = encode(msg, upstream=sender)
        back = decode(data, upstream=receiver)
        assert isinstance(back, Upstream)
        nbytes += len(data)
        frames += 1
        got["targets"].append(back.targets)
        if back.torques is not None:
            got["torques"].append(back.torques)
        if back.target_velocities is not None:
            got["target_velocities"].append(back.target_velocities)
    max_error: dict[str, float] = {}
    rms_error: dict[str, float] = {}
    sent_arrays = {"targets": targets, "torques": torques, "target_velocities": target_velocities}
    for name, sent in sent_arrays.items():
        if sent is not None:
            _errors(name, np.concatenate(got[name]), sent, max_error, rms_error)
    return EncodingReport(frames, nbytes, targets.shape[0] * timestep, max_error, rms_error)


def measure_snapshots(
    positions: Array,
    quaternions: Array,
    *,
    rate: float,
    encoding: SnapshotEncoding | None = None,
    viewer: int | None = None,
    near: float = NEAR_M,
) -> EncodingReport:
    """positions (T, A, nb, 3) [m] and quaternions (T, A, nb, 4) of A avatars, sent as
    `rate` [Hz] snapshots on one connection (the first is full). `viewer`: the avatar
    whose root is the viewer's place, for the coarseness by distance of
    `snapshot_interest` (None: full steps for all). Errors: "positions" [m] per
    coordinate, "angle" [rad] of the rotation between sent and received, and
    "seen_angle" [rad]: position errors as angles from the viewer (with a viewer)."""
    encoding = encoding or SnapshotEncoding()
    sender, receiver = SnapshotHistory(), SnapshotHistory()
    steps, avatars = positions.shape[:2]
    pos_back = np.empty_like(positions)
    quat_back = np.empty_like(quaternions)
    nbytes = 0
    coarse: tuple[int, ...] | None = None
    for i in range(steps):
        bodies = [
            AvatarBodies(PlayerId(a), positions[i, a], quaternions[i, a]) for a in range(avatars)
        ]
        if viewer is not None:
            coarse = view(positions[i, viewer, 0], positions[i, :, 0], coarse, near)
        msg = Snapshot(i, i / rate, bodies, full=i == 0, encoding=encoding, coarse=coarse or ())
        data = encode(msg, snapshots=sender)
        back = decode(data, snapshots=receiver)
        assert isinstance(back, Snapshot)
        nbytes += len(data)
        for a, b in enumerate(back.bodies):
            pos_back[i, a], quat_back[i, a] = b.positions, b.quaternions
    max_error: dict[str, float] = {}
    rms_error: dict[str, float] = {}
    _errors("positions", pos_back, positions, max_error, rms_error)
    # q and -q are one rotation: compare up to sign.
    dots = np.abs((quat_back * quaternions).sum(axis=-1)) / np.linalg.norm(quat_back, axis=-1)
    angle = 2.0 * np.arccos(np.clip(dots, 0.0, 1.0))
    max_error["angle"] = float(angle.max())
    rms_error["angle"] = float(np.sqrt(np.mean(angle**2)))
    if viewer is not None:
        eye = positions[:, viewer, 0][:, None, None, :]  # (T, 1, 1, 3)
        dist = np.linalg.norm(positions - eye, axis=-1)  # (T, A, nb)
        err = np.linalg.norm(pos_back - positions, axis=-1)
        seen = err / np.maximum(dist, 0.25)  # nearer than 25 cm: as if at 25 cm
        max_error["seen_angle"] = float(seen.max())
        rms_error["seen_angle"] = float(np.sqrt(np.mean(seen**2)))
    return EncodingReport(steps, nbytes, steps / rate, max_error, rms_error)


def _quat_axis_angle(axis: Array, angle: Array) -> Array:
    """(T, 4) from a unit axis (3,) and angles (T,)."""
    return np.concatenate([np.cos(angle / 2)[:, None], np.sin(angle / 2)[:, None] * axis], 1)


def _quat_mul(a: Array, b: Array) -> Array:
    """Row-wise Hamilton product of (T, 4) arrays."""
    aw, ax, ay, az = a.T
    bw, bx, by, bz = b.T
    return np.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        axis=1,
    )


def lively_dancers(
    avatars: int, seconds: float = 2.0, rate: float = 60.0, nb: int = 22
) -> tuple[Array, Array]:
    """The protocol's reference stream of avatars that move every body (docs/protocol.md
    4.3): (T, A, nb, 3) positions and (T, A, nb, 4) quaternions. Each avatar walks at about
    1.2 m/s while turning slowly; its bodies swing by 2-15 cm and rotate by 0.1-0.6 rad at
    0.5-2.5 Hz about their own axes."""
    t = np.arange(int(seconds * rate)) / rate
    pos = np.empty((t.size, avatars, nb, 3))
    quat = np.empty((t.size, avatars, nb, 4))
    for a in range(avatars):
        rng = np.random.default_rng(100 + a)
        yaw = rng.uniform(-np.pi, np.pi) + 0.3 * t
        heading = np.stack([np.cos(yaw), np.sin(yaw), np.zeros_like(t)], 1)
        root = np.array([rng.uniform(-3, 3), rng.uniform(-3, 3), 0.95])
        root = root + np.cumsum(1.2 * heading / rate, axis=0)
        root[:, 2] += 0.03 * np.sin(2 * np.pi * 1.8 * t)
        turn = _quat_axis_angle(np.array([0.0, 0.0, 1.0]), yaw)
        for b in range(nb):
            offset = np.zeros(3) if b == 0 else rng.normal(0, 0.35, 3)
            swing = np.zeros((t.size, 3))
            if b:
                for _ in range(2):
                    f, amp = rng.uniform(0.5, 2.5), rng.uniform(0.02, 0.15)
                    swing += amp * np.sin(2 * np.pi * f * t[:, None] + rng.uniform(0, 6, 3))
            local = offset + swing  # in the heading frame
            c, s = np.cos(yaw)[:, None], np.sin(yaw)[:, None]
            world = np.concatenate(
                [c * local[:, :1] - s * local[:, 1:2], s * local[:, :1] + c * local[:, 1:2]], 1
            )
            pos[:, a, b] = root + np.concatenate([world, local[:, 2:]], 1)
            axis = rng.normal(size=3)
            axis /= np.linalg.norm(axis)
            f, amp = rng.uniform(0.5, 2.5), rng.uniform(0.1, 0.6)
            angle = rng.uniform(-1, 1) + amp * np.sin(2 * np.pi * f * t + rng.uniform(0, 6))
            quat[:, a, b] = _quat_mul(turn, _quat_axis_angle(axis, angle))
    return pos, quat
