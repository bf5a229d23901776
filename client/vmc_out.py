"""Sending the physically generated pose back out over VMC, for a VTuber's usual renderer."""

from __future__ import annotations

import asyncio

import numpy as np

from pliant.client.motion.pose import Pose
from pliant.client.player import Player
from pliant.shared.protocol import AvatarBodies
from pliant.shared.rotations import quat_conj, quat_mul
from pliant.shared.skeleton import BONE_PARENTS


def bodies_to_pose(bodies: AvatarBodies, names: tuple[str, ...]) -> Pose:
    """Local bone rotations from world body orientations (bone frames are world-aligned at rest)."""
    world = {
        n: bodies.quaternions[i] / np.linalg.norm(bodies.quaternions[i])
        for i, n in enumerate(names)
    }
    rots = {}
    for n, q in world.items():
        parent = BONE_PARENTS[n]
        rots[n] = (
            q if parent is None or parent not in world else quat_mul(quat_conj(world[parent]), q)
        )
    return Pose(np.asarray(bodies.positions[0], dtype=np.float64), rots)


async def forward_vmc(player: Player, host: str, port: int, rate: float = 60.0) -> None:
    """Send the player's avatar, as the room simulates it, to a VMC receiver at `rate` Hz."""
    from pliant.client.input.vmc import VmcSender

    sender = VmcSender(host, port, skeleton=player.avatar.description.skeleton)
    names = player.avatar.bodies
    t = 0.0
    while True:
        snap = player.latest
        if snap is not None and player.player_id is not None:
            mine = [b for b in snap.bodies if b.player_id == player.player_id]
            if mine:
                sender.send_pose(bodies_to_pose(mine[0], names), t)
        t += 1.0 / rate
        await asyncio.sleep(1.0 / rate)
