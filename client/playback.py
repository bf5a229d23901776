"""Smooth playback of a snapshot stream (docs/protocol.md 4.3.3), as the spectator page's
`SnapshotBuffer` (web/src/interp.js) does it: each avatar is drawn between the two
snapshots that carried it (positions lerped, quaternions slerped), `delay` behind the
newest. The server sends a player's own avatar in every snapshot and the others every
other one, so `delay` must be at least one carrying interval (1/30 s) plus the jitter.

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


@dataclass
class Track:
    """One player's samples: (server time, pose), oldest first."""

    samples: deque[tuple[float, Pose]] = field(default_factory=deque)


@dataclass
class Playback:
    """The avatars of one snapshot stream, playable at any server time of the last `keep`
    seconds: `push` each decoded snapshot in order, `sample(time)`."""

    keep: float = 1.0  # [s] of server time kept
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
        """Every avatar at server time `time`: between its two samples around it; before
        its first, its first; after its newest (its next not come yet), its newest,
        held."""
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
            (ta, a), (tb, b) = s[i - 1], s[i]
            out[pid] = interpolate(a, b, (time - ta) / (tb - ta))
        return out
