"""Joins that cannot succeed or whose client has gone cost the room nothing: ghost joins
are dropped, a full room answers at once, a flood of joins waits in a bounded queue or is
told when to retry. Over real websockets against a real server."""

from __future__ import annotations

import asyncio
import contextlib
import threading
from collections.abc import Iterator

from pliant.server.threads import background_executor
from pliant.shared.protocol import Refuse, Welcome


@contextlib.contextmanager
def compiles_held() -> Iterator[None]:
    """Hold the background thread (model compiles) until the block ends: whatever is
    answered meanwhile was answered before any compile."""
    release, holding = threading.Event(), threading.Event()

    def hold() -> None:
        holding.set()
        release.wait(300)

    done = background_executor().submit(hold)
    assert holding.wait(30)
    try:
        yield
    finally:
        release.set()
        done.result(30)


def test_hellos_whose_clients_left_never_reach_the_room(
    server, http, new_room, hello, wire
) -> None:
    room = new_room("ghosts")
    hub = server.server.hubs["ghosts"]
    ghosts, live = 8, 2

    async def ghost() -> None:
        peer = await wire.Peer.open(server.ws_url("ghosts"))
        await peer.send(hello("ghost"))
        await peer.close()  # at once: no Welcome awaited

    async def scenario() -> list[int]:
        first = await wire.Peer.open(server.ws_url("ghosts"))
        warm = await first.join(
            hello("warm"), timeout=60
        )  # the avatar is built (cached) from now on
        await first.leave()
        await wire.until(lambda: not room.players, timeout=30, what="the first player to leave")

        async def joined(k: int) -> Welcome:
            peer = await wire.Peer.open(server.ws_url("ghosts"))
            return await peer.join(hello(f"live{k}"), timeout=60)

        results = await asyncio.gather(
            *(ghost() for _ in range(ghosts)), *(joined(k) for k in range(live))
        )
        welcomes = [w for w in results if isinstance(w, Welcome)]
        assert len(welcomes) == live and warm.player_id not in [w.player_id for w in welcomes]
        await wire.until(lambda: len(hub.sessions) == live, timeout=30, what="ghosts to end")
        ids = sorted(w.player_id for w in welcomes)
        assert sorted(room.players) == ids  # the live ones only
        assert sorted(room.sim.room.avatars) == ids
        assert all(p.connected for p in room.players.values())
        return ids

    wire.run(scenario(), timeout=120)
    assert wire.metric(http.get("/metrics").text, "pliant_joins_dropped_total", "ghosts") == ghosts


async def hellos_while_compiles_are_held(wire, room, url, hello, n: int, answered: int):
    """n clients say Hello at once while the compile thread is held; wait until `answered`
    of them have their answer. -> (those answers, the peers still waiting: answered after
    the compiles are let go)."""
    first = await wire.Peer.open(url)
    await first.join(hello("first"), timeout=60)  # in the room; the avatar built and cached
    got: dict[int, list] = {}
    with compiles_held():

        async def hi(k: int):  # each says Hello as it opens: a silent socket is closed
            peer = await wire.Peer.open(url)
            await peer.send(hello(f"p{k}"))
            return peer

        peers = await asyncio.gather(*(hi(k) for k in range(n)))
        got = {id(p): [] for p in peers}

        def enough() -> bool:
            for p in peers:
                got[id(p)] += p.drain()
            # the others' joins are admitted one by one as their sessions reach the room
            in_queue = room.members.queued == n - answered
            return sum(bool(v) for v in got.values()) >= answered and in_queue

        await wire.until(enough, timeout=60, what=f"{answered} answers, {n - answered} queued")
        waiting = [p for p in peers if not got[id(p)]]
        assert len(waiting) == n - answered
    answers = [a for p in peers for a in got[id(p)]]
    later = [await p.next(Welcome, Refuse, timeout=60) for p in waiting]
    return answers, later


def test_a_full_room_refuses_at_once_while_earlier_joins_still_compile(
    server, new_room, hello, wire
) -> None:
    room = new_room("crowded", max_players=3)
    n = 6

    async def scenario():
        # one player in, two places left: two joins wait for their compile, the rest are told
        return await hellos_while_compiles_are_held(
            wire, room, server.ws_url("crowded"), hello, n, n - 2
        )

    refused, later = wire.run(scenario(), timeout=180)
    assert [type(r) for r in refused] == [Refuse] * (n - 2)
    assert [r.code for r in refused] == ["room_full"] * (n - 2)
    assert all(isinstance(a, Welcome) for a in later) and len(later) == 2
    assert len(room.players) == 3


def test_joins_beyond_the_queue_are_told_when_to_retry(server, http, new_room, hello, wire) -> None:
    room = new_room("rush", max_players=32)
    room.members.join_queue = 2  # one compiling and two waiting; a fourth is refused
    n = 7

    async def scenario():
        return await hellos_while_compiles_are_held(
            wire, room, server.ws_url("rush"), hello, n, n - 3
        )

    refused, welcomed = wire.run(scenario(), timeout=180)
    assert [r.code for r in refused] == ["room_busy"] * (n - 3)
    assert all("retry in" in r.message for r in refused)
    assert all(isinstance(w, Welcome) for w in welcomed) and len(welcomed) == 3
    assert len(room.players) == 4
    assert wire.metric(http.get("/metrics").text, "pliant_joins_busy_total", "rush") == n - 3
