"""The snapshot fan-out (server/hub.py): each player's connection gets its own avatar in
every snapshot at full steps and the others every other snapshot, as coarse as their
distance allows (at least OTHERS), a spectator every avatar every other snapshot at
OTHERS, over real websockets."""

from __future__ import annotations

import itertools
import socket
from typing import Any

import numpy as np

from pliant.shared.errors import ProtocolError
from pliant.shared.protocol import Hello, Snapshot, Upstream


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
        """The coarseness of each avatar in the peer's next snapshots once all three
        showed (the others come every other snapshot; their frames decoded against the
        peer's own history)."""
        seen: dict[int, int] = {}
        for _ in range(200):
            snap = await peer.next(Snapshot)
            if snap.tick > peer.welcome.server_step + 50:
                seen.update(_coarse(snap))
                if len(seen) == 3:
                    return seen
        raise AssertionError("no snapshots with all three avatars")

    async def scenario() -> None:
        peers = [await wire.Peer.open(server.ws_url("far")) for _ in range(4)]
        a, b, c = [(await p.join(hello(n))).player_id for p, n in zip(peers, "abc", strict=False)]
        await peers[3].join(Hello("eve", mode="spectator"))
        # NEAR_M = 2 m: 2 to 4 m twice as coarse, 8 m and beyond 2^3 times; one's own at
        # full steps, the others at least OTHERS = 1 coarse
        assert await seen_by(peers[0]) == {a: 0, b: 1, c: 3}
        assert await seen_by(peers[2]) == {a: 3, b: 3, c: 0}
        assert await seen_by(peers[3]) == {a: 1, b: 1, c: 1}  # a spectator: no place known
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


def test_a_reader_that_stops_has_no_more_in_flight_than_the_servers_small_buffers(
    server, http, admin, hello, wire
) -> None:
    """A player's connection stops reading, with the server's own buffers as they are.
    What the server writes for it before it skips its snapshots is bounded by the
    reader's receive buffer, the server's kernel send buffer (SEND_BUFFER_BYTES, which
    the kernel counts twice) and the transport's (WRITE_HIGH_BYTES), plus a few frames:
    that bounds the age of the newest snapshot once it reads again."""
    from pliant.server.session import SEND_BUFFER_BYTES, WRITE_HIGH_BYTES

    r = http.post("/rooms", json={"name": "stop", "scene": "empty"}, headers=admin)
    assert r.status_code == 201, r.text
    hub = server.server.hubs["stop"]

    async def scenario() -> None:
        actor = await wire.Peer.open(server.ws_url("stop"))
        await actor.join(hello("ada"))
        slow = await wire.Peer.open(server.ws_url("stop"))
        sock = slow.ws.transport.get_extra_info("socket")
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
        await slow.join(hello("bob"))
        await slow.next(Snapshot)
        (session,) = [s for s in hub.sessions if s.player and s.player.name == "bob"]
        rcvbuf = sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF)
        slow.ws.transport.pause_reading()
        read_before = session.bytes_queued
        await wire.until(
            lambda: session.snapshots_skipped >= 1, timeout=120.0, what="a skipped snapshot"
        )
        in_flight = session.bytes_queued - read_before
        # before, 64 KiB (128 as the kernel counts) and the transport's 64 KiB: about
        # 200 KiB, 20 s of this room's snapshots
        # (loopback's window can exceed the receive buffer by a segment: 2 * rcvbuf)
        assert 2 * SEND_BUFFER_BYTES + WRITE_HIGH_BYTES <= 64 * 1024
        bound = 2 * rcvbuf + 128 * 1024  # below the old buffers' 192 KiB
        assert in_flight <= bound, (in_flight, bound)
        await actor.close()
        await slow.close()

    try:
        wire.run(scenario(), timeout=180.0)  # the until() below waits up to 120 s
    finally:
        http.delete("/rooms/stop", headers=admin)


def test_each_player_gets_its_own_last_played_step_echoed_and_a_spectator_none(
    server, new_room, hello, wire, avatar
) -> None:
    """Snapshot.echo: a player's connection gets the client step last played into its own
    avatar (what a client measures its input latency by); bob numbers his steps 5000
    apart from ada's, so that an echo of the other player's step shows."""
    room = new_room("echo")

    async def scenario() -> None:
        peers = [await wire.Peer.open(server.ws_url("echo")) for _ in range(3)]
        wa = await peers[0].join(hello("ada", mode="thin"))
        wb = await peers[1].join(hello("bob", mode="thin"))
        await peers[2].join(Hello("eve", mode="spectator"))
        steps = [wa.server_step, wb.server_step + 5000]
        sent: list[set[int]] = [set(), set()]
        echoes: list[list[tuple[int, int]]] = [[], [], []]  # (tick, echo) per peer
        targets = np.zeros((10, avatar.nv))

        # 400 steps each, sent at once: the room plays them one a tick, at its lag
        for k in range(40):
            for i in range(2):
                await peers[i].send(Upstream(steps[i] + 10 * k, targets, np.ones(10)))
                sent[i].update(range(steps[i] + 10 * k, steps[i] + 10 * k + 10))

        async def echoed() -> bool:
            await wire.on_tick(room, lambda sim: sim.tick)
            for i, peer in enumerate(peers):
                for snap in peer.drain():
                    if isinstance(snap, Snapshot):
                        echoes[i].append((snap.tick, snap.echo))
            return all(sum(e is not None for _, e in got) >= 20 for got in echoes[:2])

        await wire.until(echoed, timeout=30.0, what="20 echoed snapshots per player")
        for i in range(2):
            played = [e for _, e in echoes[i] if e is not None]
            assert set(played) <= sent[i], f"player {i} was echoed steps it did not send"
            assert played == sorted(played)  # the room plays a player's steps in order
            assert len(set(played)) >= 2  # it follows the steps played
        assert echoes[2] and all(e is None for _, e in echoes[2])  # the spectator
        for p in peers:
            await p.close()

    wire.run(scenario())


def test_a_loop_behind_the_room_sends_the_newest_snapshot_with_every_join_and_leave() -> None:
    from pliant.server.hub import NEWEST_AFTER, Hub, newest
    from pliant.server.room import Room
    from pliant.shared.protocol import PlayerId
    from pliant.shared.room.scene import Scene

    hub = Hub(Room("behind", Scene()))
    snaps = [
        Snapshot(tick=10, server_time=0.02, joined=[PlayerId(1)]),
        Snapshot(tick=18, server_time=0.036, left=[PlayerId(2)]),
        Snapshot(tick=26, server_time=0.052, joined=[PlayerId(3)]),
    ]
    alone = (snaps[2], {1: 5})
    assert newest(hub, alone) is alone  # nothing waited: as it came
    hub.snapshots.put_nowait((snaps[1], {1: 100}))
    assert newest(hub, alone) is alone  # a moment's hiccup: each in turn
    hub.snapshots.get_nowait()
    for k, snap in enumerate(snaps[1:] * NEWEST_AFTER):
        hub.snapshots.put_nowait((snap, {1: 100 + k}))
    snap, echoes = newest(hub, (snaps[0], {1: 99}))
    last = 2 * NEWEST_AFTER - 1
    assert (snap.tick, echoes) == (26, {1: 100 + last})  # the newest, with its own echoes
    assert set(snap.joined) == {1, 3} and set(snap.left) == {2}
    assert hub.snapshots.empty()


def test_a_players_own_avatar_comes_in_every_snapshot_the_others_every_other(
    server, http, admin, hello, wire
) -> None:
    """snapshot_rate over real websockets: in a player's stream its own avatar is in every
    snapshot, each other avatar in every other one (never missing from two in a row); a
    spectator gets every avatar every other snapshot, half of them in each."""
    spawns = [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [1.0, 1.0, 0.0]]
    r = http.post(
        "/rooms", json={"name": "turns", "scene": "empty", "spawns": spawns}, headers=admin
    )
    assert r.status_code == 201, r.text

    async def stream(peer: Any, everyone: set[int], n: int = 30) -> list[set[int]]:
        """The players in each of the peer's next `n` snapshots once two in a row showed
        all of `everyone` (every join went through: joins take their time)."""
        got: list[set[int]] = []
        while len(got) < n + 2:
            snap = await peer.next(Snapshot, ProtocolError)
            assert isinstance(snap, Snapshot), snap  # every frame decodes
            got.append({int(b.player_id) for b in snap.bodies})
            if len(got) == 2 and got[0] | got[1] != everyone:
                got = got[1:]  # not everyone there yet
        return got[2:]

    async def scenario() -> None:
        peers = [await wire.Peer.open(server.ws_url("turns")) for _ in range(5)]
        ids = [(await p.join(hello(n))).player_id for p, n in zip(peers, "abcd", strict=False)]
        await peers[4].join(Hello("eve", mode="spectator"))
        everyone = set(ids)
        for peer, own in ((peers[0], ids[0]), (peers[3], ids[3]), (peers[4], None)):
            got = await stream(peer, everyone)
            for pid in everyone - {own}:
                missing = [pid not in s for s in got]
                assert any(missing), f"{pid} came in every snapshot"
                assert not any(a and b for a, b in itertools.pairwise(missing)), (
                    f"{pid} missing from two snapshots in a row: {got}"
                )
            if own is not None:
                assert all(own in s for s in got)  # its own: every snapshot
            else:  # 4 avatars in turns: 2 a snapshot while none is late
                assert sum(len(s) for s in got) <= 2 * len(got) + 8  # + late ones
        for p in peers:
            await p.close()

    try:
        wire.run(scenario())
    finally:
        http.delete("/rooms/turns", headers=admin)


def test_every_viewer_decodes_the_snapshot_it_would_get_alone() -> None:
    """encode_views over the sans-I/O connections of 8 players and 2 spectators: each
    frame, decoded by that viewer's own client against its own history, is its echo, its
    own avatar at full steps in every snapshot, exactly the avatars whose turn it is for
    it (`carried`) at its own coarseness (`view`), every pose within half a step of its
    grid, and the first frame of a late joiner, or one whose stream started over, full.
    A frame shared by viewers who see differently would fail here."""
    from pliant.bench.server_snapshots import open_pair
    from pliant.server.hub import Seen, Viewer, encode_views
    from pliant.shared.protocol import AvatarBodies, PlayerId
    from pliant.shared.protocol.bandwidth import lively_dancers
    from pliant.shared.protocol.snapshot_interest import OTHERS, view
    from pliant.shared.protocol.snapshot_rate import carried

    players, spectators, steps = 8, 2, 36
    pos, quat = lively_dancers(players, seconds=steps / 60)
    pairs = [open_pair() for _ in range(players + spectators)]
    own = [PlayerId(v + 1) if v < players else None for v in range(len(pairs))]
    joins = [0, 0, 3, 0, 7, 0, 0, 12, 0, 5]  # the snapshot each viewer's stream starts at
    seen = [Seen() for _ in pairs]
    sent_so_far = [0] * len(pairs)
    ids = list(range(1, players + 1))
    for t in range(steps):
        snap = Snapshot(
            t,
            t / 60,
            [AvatarBodies(PlayerId(a + 1), pos[t, a], quat[t, a]) for a in range(players)],
        )
        if t == 20:  # viewer 1 reconnects: a new stream, fresh
            pairs[1] = open_pair()
            sent_so_far[1], seen[1] = 0, Seen()
        behind = {3} if t in (15, 16, 17) else set()  # a slow reader skips three
        active = [v for v in range(len(pairs)) if t >= joins[v] and v not in behind]
        viewers = [
            Viewer(
                pairs[v][1],
                own[v],
                sent_so_far[v] == 0,
                seen[v],
                None if own[v] is None else 7000 * v + t,
            )
            for v in active
        ]
        roots = pos[t, :, 0]
        want = {}
        for v, viewer in zip(active, viewers, strict=True):
            mine = None if own[v] is None else int(own[v]) - 1
            carry = (
                (True,) * players if viewer.fresh else carried(t, ids, own[v], seen[v].carried_at)
            )
            coarse = view(
                None if mine is None else roots[mine],
                roots,
                [seen[v].coarse.get(p) for p in ids],
                own=mine,
                least=OTHERS,
            )
            want[v] = {p: c for p, c, s in zip(ids, coarse, carry, strict=True) if s}
        for v, s in zip(active, encode_views(snap, viewers, t), strict=True):
            seen[v] = s
        for v, viewer in zip(active, viewers, strict=True):
            client, server = pairs[v]
            for frame in server.data_to_send():
                client.receive_data(frame)
            got = client.events_received()
            assert client.error_count == 0, client.last_error
            assert len(got) == 1 and isinstance(got[0], Snapshot)
            msg = got[0]
            assert msg.echo == viewer.echo, f"viewer {v} at {t}: another's echo"
            assert msg.full == viewer.fresh
            coarse = msg.coarse or (0,) * len(msg.bodies)
            assert {int(b.player_id): c for b, c in zip(msg.bodies, coarse, strict=True)} == want[v]
            if own[v] is not None:
                assert want[v][int(own[v])] == 0  # its own: every snapshot, full steps
            for b, c in zip(msg.bodies, coarse, strict=True):
                a = int(b.player_id) - 1
                step = 2.0 ** -(10 - c)
                assert np.abs(b.positions - pos[t, a]).max() <= step / 2 + 1e-9
                dots = np.abs((b.quaternions * quat[t, a]).sum(axis=1))
                assert dots.min() > 1 - 4 * 2.0 ** -(11 - c)
            sent_so_far[v] += 1
