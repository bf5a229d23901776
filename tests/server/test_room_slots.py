"""A running room with avatar slots: joins and leaves through the physics thread, in place."""

from __future__ import annotations

import asyncio
import threading

from pliant.server.room import Room
from pliant.shared.avatar import AvatarModel
from pliant.shared.config import Method
from pliant.shared.protocol import Snapshot
from pliant.shared.room.scene import Scene


def test_joins_and_leaves_are_written_into_slots_while_the_room_ticks(
    avatar: AvatarModel,
) -> None:
    room = Room("slots", Scene(), avatar_slots=2)
    model = room.sim.model
    seen: list[set[int]] = []
    both = threading.Event()

    def on_snapshot(snap: Snapshot) -> None:
        ids = {int(a.player_id) for a in snap.bodies}
        seen.append(ids)
        if len(ids) == 2:
            both.set()

    room.on_snapshot(on_snapshot)

    async def scenario() -> tuple[int, int]:
        room.start()
        a = await room.join("a", avatar, Method.PLIANT, "full")
        b = await room.join("b", avatar, Method.PLIANT, "full")
        assert await asyncio.to_thread(both.wait, 10)
        await room.leave(a.player_id)
        return a.player_id, b.player_id

    try:
        a, b = asyncio.run(scenario())
        state = room.call(
            lambda sim: (sim.model is model, set(sim.room.avatars), len(sim.room.slots))
        ).result(5)
    finally:
        room.stop()
    assert room.error is None
    assert state == (True, {b}, 1)  # never recompiled; the leaver's slot is free again
    assert {a, b} in seen  # both in the snapshots: the written slot is a player's avatar
