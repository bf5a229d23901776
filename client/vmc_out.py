"""Sending the physically generated pose back out over VMC, for a VTuber's usual renderer."""

from __future__ import annotations

import asyncio
import math
import time
from collections.abc import Awaitable, Callable

import numpy as np

from pliant.client.motion.pose import Pose
from pliant.client.player import Player
from pliant.shared.errors import ConfigError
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


async def forward_vmc(
    player: Player,
    host: str,
    port: int,
    rate: float = 60.0,
    *,
    clock: Callable[[], float] = time.monotonic,
    sleep: Callable[[float], Awaitable[None]] = asyncio.sleep,
) -> None:
    """Send the player's avatar, as the room simulates it, to a VMC receiver at `rate` Hz.

    /VMC/Ext/T is the time [s] since forwarding began on `clock`, so a receiver sees real
    time even when a frame comes late; frames are due every 1/rate s from the start, not
    1/rate s after the previous one's work (a late frame does not delay the next ones)."""
    from pliant.client.input.vmc import VmcSender

    if not (math.isfinite(rate) and 0 < rate <= 1000):
        raise ConfigError(f"VMC out rate = {rate!r} must be in (0, 1000] Hz")
    sender = VmcSender(host, port, skeleton=player.avatar.description.skeleton)
    names = player.avatar.bodies
    period = 1.0 / rate
    start = clock()
    due = start
    try:
        while True:
            snap = player.latest
            if snap is not None and player.player_id is not None:
                mine = [b for b in snap.bodies if b.player_id == player.player_id]
                if mine:
                    sender.send_pose(bodies_to_pose(mine[0], names), clock() - start)
            now = clock()
            due += period
            if due < now - period:  # far behind (a stall): resume from now, not in a burst
                due = now
            await sleep(max(due - now, 0.0))
    finally:
        sender.close()
