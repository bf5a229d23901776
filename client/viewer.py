"""Watching the room in a MuJoCo viewer window (where a display exists).

The window shows a local copy of the room rebuilt from the snapshots: one
avatar per player, posed from its bodies. Every avatar is drawn with this
client's own avatar model (snapshots carry poses, not models); props are
not drawn. The others come every other snapshot: the window plays each avatar
between the snapshots that carried it (`playback.Playback`), DELAY_S behind the
newest.
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import Mapping
from dataclasses import dataclass

import mujoco

from pliant.client.playback import Playback, Pose
from pliant.client.player import Player
from pliant.client.reconstruct import qpos_from_bodies
from pliant.shared.avatar import AvatarModel
from pliant.shared.protocol import Snapshot
from pliant.shared.room.model import AvatarEntry, Placement, RoomModel, compile_room
from pliant.shared.room.scene import Scene

DELAY_S = 0.1
"""[s] behind the newest snapshot (the page's default): three carrying intervals of the
others (1/30 s each), so that jitter rarely leaves one without its next sample."""
CREEP = 0.02
"""[s/s] how fast the server-clock estimate may drift down (web/src/interp.js ServerClock)."""


@dataclass
class RoomView:
    """A kinematic copy of the room: call `show(snapshot)` or `pose(poses)` to pose it."""

    avatar: AvatarModel
    room: RoomModel | None = None
    data: mujoco.MjData | None = None

    def show(self, snap: Snapshot) -> bool:
        """Pose the copy as `snap` has it; True when the model was rebuilt."""
        return self.pose({int(b.player_id): (b.positions, b.quaternions) for b in snap.bodies})

    def pose(self, poses: Mapping[int, Pose]) -> bool:
        """Pose the copy (player id -> body poses); True when the set of players changed
        and the model was rebuilt."""
        ids = sorted(poses)
        rebuilt = self.room is None or sorted(self.room.avatars) != ids
        if rebuilt:
            entries = [AvatarEntry(pid, self.avatar, placement=Placement()) for pid in ids]
            self.room = compile_room(Scene("view"), entries)
            self.data = mujoco.MjData(self.room.model)
        assert self.room is not None and self.data is not None
        for pid, (positions, quaternions) in poses.items():
            idx = self.room.avatars[pid]
            near = self.data.qpos[idx.qpos].copy()
            self.data.qpos[idx.qpos] = qpos_from_bodies(
                self.avatar, positions, quaternions, Placement(), near
            )
        mujoco.mj_kinematics(self.room.model, self.data)
        return rebuilt


def server_offset(offset: float | None, server_time: float, now: float, dt: float) -> float:
    """The server clock's offset (server - local) after a snapshot of `server_time`
    arrived at `now`, `dt` after the last: up at once to the earliest arrivals, down
    by at most CREEP a second (so jitter does not shake the playback)."""
    sample = server_time - now
    if offset is None or abs(sample - offset) > 1.0:  # a new stream, a pause: afresh
        return sample
    return sample if sample > offset else max(sample, offset - CREEP * dt)


async def watch(player: Player, rate: float = 120.0, delay: float = DELAY_S) -> None:
    """Open a passive MuJoCo viewer and play the player's snapshots in it, `delay` behind
    the newest (`player.latest` is polled at `rate`: a snapshot missed between two polls
    only widens its avatars' interpolation)."""
    import mujoco.viewer

    view = RoomView(player.avatar)
    playback = Playback()
    handle = None
    offset: float | None = None
    last: Snapshot | None = None
    polled = time.monotonic()
    while True:
        now = time.monotonic()
        snap = player.latest
        if snap is not None and snap is not last:
            last = snap
            offset = server_offset(offset, float(snap.server_time), now, now - polled)
            playback.push(snap)
        polled = now
        poses = {} if offset is None else playback.sample(now + offset - delay)
        if poses:
            if view.pose(poses) or handle is None:
                if handle is not None:
                    handle.close()
                assert view.room is not None
                handle = mujoco.viewer.launch_passive(view.room.model, view.data)
            elif handle.is_running():
                handle.sync()
            else:
                return
        await asyncio.sleep(1.0 / rate)
