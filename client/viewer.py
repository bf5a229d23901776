"""Watching the room in a MuJoCo viewer window (where a display exists).

The window shows a local copy of the room rebuilt from the snapshots: one
avatar per player, posed from its bodies. Every avatar is drawn with this
client's own avatar model (snapshots carry poses, not models); props are
not drawn.
"""

from __future__ import annotations

import asyncio
from dataclasses import dataclass

import mujoco

from pliant.client.player import Player
from pliant.client.reconstruct import qpos_from_bodies
from pliant.shared.avatar import AvatarModel
from pliant.shared.protocol import Snapshot
from pliant.shared.room.model import AvatarEntry, Placement, RoomModel, compile_room
from pliant.shared.room.scene import Scene


@dataclass
class RoomView:
    """A kinematic copy of the room: call `show(snapshot)` to pose it."""

    avatar: AvatarModel
    room: RoomModel | None = None
    data: mujoco.MjData | None = None

    def show(self, snap: Snapshot) -> bool:
        """Pose the copy; True when the set of players changed and the model was rebuilt."""
        ids = sorted(int(b.player_id) for b in snap.bodies)
        rebuilt = self.room is None or sorted(self.room.avatars) != ids
        if rebuilt:
            entries = [AvatarEntry(pid, self.avatar, placement=Placement()) for pid in ids]
            self.room = compile_room(Scene("view"), entries)
            self.data = mujoco.MjData(self.room.model)
        assert self.room is not None and self.data is not None
        for b in snap.bodies:
            idx = self.room.avatars[int(b.player_id)]
            near = self.data.qpos[idx.qpos].copy()
            self.data.qpos[idx.qpos] = qpos_from_bodies(
                self.avatar, b.positions, b.quaternions, Placement(), near
            )
        mujoco.mj_kinematics(self.room.model, self.data)
        return rebuilt


async def watch(player: Player, rate: float = 60.0) -> None:
    """Open a passive MuJoCo viewer and keep it on the player's latest snapshot."""
    import mujoco.viewer

    view = RoomView(player.avatar)
    handle = None
    while True:
        snap = player.latest
        if snap is not None and snap.bodies:
            if view.show(snap) or handle is None:
                if handle is not None:
                    handle.close()
                assert view.room is not None
                handle = mujoco.viewer.launch_passive(view.room.model, view.data)
            elif handle.is_running():
                handle.sync()
            else:
                return
        await asyncio.sleep(1.0 / rate)
