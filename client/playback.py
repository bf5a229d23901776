"""Smooth playback of a snapshot stream (docs/protocol.md 4.3.3), as the spectator page's
`SnapshotBuffer` (web/src/interp.js) does it: each avatar is drawn between the two
snapshots that carried it, `delay` behind the newest: on the cubic Hermite curve through
them whose velocities come from the samples either side (positions and quaternion
components; the quaternions then normalised), or, where the sample before or the one
after is missing, lerped and slerped. The server sends a player's own avatar in every
snapshot and the others every other one, so `delay` should be at least two carrying
intervals (2/30 s) plus the jitter for the curve, one for the straight line.

`Playback` holds per player the samples of the last `keep` seconds of server time;
`sample(t)` gives every avatar in the room at t. Pure: the caller supplies the times.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from pliant.shared.protocol import Snapshot

Array = npt.NDArray[np.float64]
Pose = tuple[Array, Array]  # positions (nb, 3) [m], unit quaternions (nb, 4)


def normalised(q: Array) -> Array:
    """Rows of q as unit quaternions."""
    out: Array = q / np.linalg.norm(q, axis=-1, keepdims=True)
    return out


def slerp(a: Array, b: Array, t: float) -> Array:
    """Row-wise spherical interpolation of unit quaternions (n, 4), the shorter way."""
    dot = (a * b).sum(axis=-1)
    sign = np.where(dot < 0, -1.0, 1.0)
    dot = np.minimum(np.abs(dot), 1.0)
    theta = np.arccos(dot)
    s = np.sin(theta)
    near = dot > 0.9995  # nearly equal: a lerp, then normalised
    safe = np.where(near, 1.0, s)
    wa = np.where(near, 1.0 - t, np.sin((1.0 - t) * theta) / safe)
    wb = np.where(near, t, np.sin(t * theta) / safe) * sign
    return normalised(wa[:, None] * a + wb[:, None] * b)


def interpolate(a: Pose, b: Pose, t: float) -> Pose:
    """The pose a fraction t (0..1) of the way from a to b."""
    if a[0].shape != b[0].shape:
        return a if t < 0.5 else b
    return a[0] + (b[0] - a[0]) * t, slerp(a[1], b[1], t)


def hermite(samples: list[tuple[float, Pose]], time: float) -> Pose:
    """The pose at `time` between samples[1] and samples[2] of four samples (time,
    pose), on the cubic Hermite curve whose velocity at each inner sample is the slope
    between its neighbours (Catmull-Rom, for uneven times too); quaternion components
    alike, their signs first aligned with samples[1]'s, then normalised."""
    (t0, (p0, q0)), (t1, (p1, q1)), (t2, (p2, q2)), (t3, (p3, q3)) = samples
    h = t2 - t1
    u = (time - t1) / h
    w1, w2 = 2 * u**3 - 3 * u**2 + 1, -2 * u**3 + 3 * u**2  # the two ends
    v1, v2 = (u**3 - 2 * u**2 + u) * h, (u**3 - u**2) * h  # their velocities

    def curve(a0: Array, a1: Array, a2: Array, a3: Array) -> Array:
        m1, m2 = (a2 - a0) / (t2 - t0), (a3 - a1) / (t3 - t1)
        out: Array = w1 * a1 + v1 * m1 + w2 * a2 + v2 * m2
        return out

    def aligned(q: Array) -> Array:
        flipped: Array = q * np.where((q * q1).sum(axis=-1, keepdims=True) < 0, -1.0, 1.0)
        return flipped

    if not p0.shape == p1.shape == p2.shape == p3.shape:
        return interpolate((p1, q1), (p2, q2), u)
    return curve(p0, p1, p2, p3), normalised(curve(aligned(q0), q1, aligned(q2), aligned(q3)))


@dataclass
class Track:
    """One player's samples: (server time, pose), oldest first."""

    samples: deque[tuple[float, Pose]] = field(default_factory=deque)


@dataclass
class Playback:
    """The avatars of one snapshot stream, playable at any server time of the last `keep`
    seconds: `push` each decoded snapshot in order, `sample(time)`."""

    keep: float = 1.0  # [s] of server time kept
    curve: bool = True  # False: always the straight line (lerp, slerp)
    tracks: dict[int, Track] = field(default_factory=dict)
    newest: float | None = None  # [s] the newest snapshot's server time

    def push(self, snap: Snapshot) -> None:
        """A `full` snapshot drops the players it leaves out, `left` drops them after it;
        an avatar a snapshot does not carry keeps its track. Time going back (a new
        stream) starts afresh."""
        t = float(snap.server_time)
        if self.newest is not None and t < self.newest:
            self.tracks.clear()
        self.newest = t
        carried = {int(b.player_id) for b in snap.bodies}
        if snap.full:
            for pid in set(self.tracks) - carried:
                del self.tracks[pid]
        for b in snap.bodies:
            track = self.tracks.setdefault(int(b.player_id), Track())
            if track.samples and track.samples[-1][0] == t:
                track.samples.pop()
            track.samples.append((t, (np.asarray(b.positions), normalised(b.quaternions))))
            while len(track.samples) > 2 and track.samples[1][0] <= t - self.keep:
                track.samples.popleft()
        for pid in snap.left:
            self.tracks.pop(int(pid), None)

    def sample(self, time: float) -> dict[int, Pose]:
        """Every avatar at server time `time`: between its two samples around it (on the
        curve where it has one more either side, else straight); before its first, its
        first; after its newest (its next not come yet), its newest, held."""
        out: dict[int, Pose] = {}
        for pid, track in self.tracks.items():
            s = track.samples
            if time >= s[-1][0]:
                out[pid] = s[-1][1]
                continue
            if time <= s[0][0]:
                out[pid] = s[0][1]
                continue
            i = len(s) - 1
            while s[i - 1][0] > time:
                i -= 1
            if self.curve and i >= 2 and i + 1 < len(s):
                out[pid] = hermite([s[i - 2], s[i - 1], s[i], s[i + 1]], time)
                continue
            (ta, a), (tb, b) = s[i - 1], s[i]
            out[pid] = interpolate(a, b, (time - ta) / (tb - ta))
        return out
