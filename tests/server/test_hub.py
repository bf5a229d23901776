"""The snapshot fan-out (server/hub.py): each player's connection gets the others as coarse
as their distance allows, a spectator everything at full steps, over real websockets."""

from __future__ import annotations

import socket
from typing import Any

import numpy as np

from pliant.shared.errors import ProtocolError
from pliant.shared.protocol import Hello, Snapshot


def _coarse(snap: Snapshot) -> dict[int, int]:
    """player id -> coarseness, as the snapshot came."""
    coarse = snap.coarse or (0,) * len(snap.bodies)
    return {int(b.player_id): c for b, c in zip(snap.bodies, coarse, strict=True)}


def test_far_avatars_come_coarse_to_players_and_full_to_spectators(
    server, http, admin, hello, wire
) -> None:
    spawns = [[0.0, 0.0, 0.0], [3.0, 0.0, 0.0], [12.0, 0.0, 0.0]]  # 3 m and 12 m from a
    r = http.post("/rooms", json={"name": "far", "scene": "empty", "spawns": spawns}, headers=admin)
    assert r.status_code == 201, r.text

    async def seen_by(peer: Any) -> dict[int, int]:
        """The coarseness of each avatar in the peer's next snapshots once all three show
        (and their frames decoded against the peer's own history)."""
        for _ in range(200):
            snap = await peer.next(Snapshot)
            if len(snap.bodies) == 3 and snap.tick > peer.welcome.server_step + 50:
                return _coarse(snap)
        raise AssertionError("no snapshot with all three avatars")

    async def scenario() -> None:
        peers = [await wire.Peer.open(server.ws_url("far")) for _ in range(4)]
        a, b, c = [(await p.join(hello(n))).player_id for p, n in zip(peers, "abc", strict=False)]
        await peers[3].join(Hello("eve", mode="spectator"))
        # NEAR_M = 2 m: 2 to 4 m twice as coarse, 8 m and beyond 2^3 times
        assert await seen_by(peers[0]) == {a: 0, b: 1, c: 3}
        assert await seen_by(peers[2]) == {a: 3, b: 3, c: 0}
        assert await seen_by(peers[3]) == {a: 0, b: 0, c: 0}  # a spectator: no place known
        for p in peers:
            await p.close()

    try:
        wire.run(scenario())
    finally:
        http.delete("/rooms/far", headers=admin)


def test_a_reader_that_stalls_gets_the_newest_snapshot_late_not_a_queue(
    server, http, admin, hello, wire
) -> None:
    """A spectator stops reading while a player moves in the room. Once the socket's
    buffers are full the server skips its snapshots instead of queueing them (its queue
    stays at most BEHIND_FRAMES deep); when it reads again, its stream still decodes
    (each connection's deltas are against what it was sent) and it is at the room's
    newest tick after a gap, not replaying the ticks it missed."""
    from pliant.server.session import BEHIND_FRAMES, TRANSPORT_KEY

    r = http.post("/rooms", json={"name": "stall", "scene": "empty"}, headers=admin)
    assert r.status_code == 201, r.text
    hub = server.server.hubs["stall"]

    async def scenario() -> None:
        actor = await wire.Peer.open(server.ws_url("stall"))
        await actor.join(hello("ada"))
        slow = await wire.Peer.open(server.ws_url("stall"))
        await slow.join(Hello("slow", mode="spectator"))
        await slow.next(Snapshot)
        (session,) = [s for s in hub.sessions if s.spectator]
        # the thinnest boundary: this connection's buffers made small, so that they fill
        # in a moment instead of after a minute of snapshots
        transport = session.ws.scope[TRANSPORT_KEY]
        transport.set_write_buffer_limits(high=512)
        transport.get_extra_info("socket").setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 4096)
        slow.ws.transport.get_extra_info("socket").setsockopt(
            socket.SOL_SOCKET, socket.SO_RCVBUF, 4096
        )
        slow.ws.transport.pause_reading()
        deepest = 0

        def skipping() -> bool:
            nonlocal deepest
            deepest = max(deepest, session._queue.qsize())
            return session.snapshots_skipped >= 30

        await wire.until(skipping, timeout=20.0, what="the server to skip snapshots")
        # a few frames more than BEHIND_FRAMES may wait for the writer's turn on a busy
        # loop; before, a stalled reader's queue grew to 240 frames (4 s) before its cut
        assert deepest <= BEHIND_FRAMES + 28, deepest
        newest = hub.room.tick
        slow.drain()
        slow.ws.transport.resume_reading()
        ticks = []
        while not ticks or ticks[-1] < newest:
            snap = await slow.next(Snapshot, ProtocolError, timeout=10.0)
            assert isinstance(snap, Snapshot), snap  # the stream still decodes
            ticks.append(snap.tick)
        # what was buffered before the skips began, then a jump: no tick in between
        steps = np.diff(ticks)
        assert steps.max() > 10 * np.median(steps), ticks
        assert not session.closed  # behind for less than SLOW_READER_S: kept

    try:
        wire.run(scenario())
    finally:
        http.delete("/rooms/stall", headers=admin)
