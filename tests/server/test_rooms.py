"""Rooms: joins and leaves that disturb nobody and do not stall the tick, places, join
tokens, leaving, dropping and resuming."""

from __future__ import annotations

import asyncio
import itertools
import math
import time
import weakref

import numpy as np
import pytest

from pliant.server.room import Room, SwapEvent, TickEvent
from pliant.server.simulation import Command
from pliant.shared.avatar import AvatarModel
from pliant.shared.config import Method
from pliant.shared.protocol import Bye, Hello, Refuse, Snapshot, Upstream, Welcome
from pliant.shared.room.model import Placement
from pliant.shared.room.scene import Scene


def swaps_of_a_moving_room(avatar: AvatarModel, wire) -> tuple[Room, list[SwapEvent], Snapshot]:
    """Player 1 swings an arm while three players join and one leaves.

    -> the room (stopped), the swaps as the physics thread made them, the last snapshot."""
    room = Room("swaps", Scene.builtin("paper"))
    events: list[SwapEvent] = []
    snapshots: list[Snapshot] = []
    room.on_swap(events.append)
    room.on_snapshot(snapshots.append)
    j = avatar.joint_names.index("rightUpperArm_rz")

    def swing(sim) -> None:  # the arm swings the other way: it is moving at the swap
        target = np.zeros(avatar.nv)
        target[j] = -1.0 if sim.qpos(1)[j] > 0 else 1.5
        sim.set_command(1, Command.check(avatar, target))

    async def scenario() -> None:
        room.start()
        try:
            first = await room.join("ada", avatar, Method.PD_STRONG, "full")
            assert first.player_id == 1
            await wire.until(lambda: room.tick > 20, what="some ticks")
            others = []
            for k in range(3):
                await wire.on_tick(room, swing)
                others.append(await room.join(f"p{k}", avatar, Method.PLIANT, "full"))
            await wire.on_tick(room, swing)
            await room.leave(others[1].player_id)
            await wire.until(lambda: len(snapshots) > 0 and snapshots[-1].tick > events[-1].tick)
        finally:
            room.stop()

    wire.run(scenario())
    return room, events, snapshots[-1]


def test_joins_and_leaves_keep_everyone_elses_state_exactly(avatar: AvatarModel, wire) -> None:
    # How late ticks run during joins is a benchmark figure (pliant bench server), not a
    # test: this machine is shared. Here: the state of everyone who stays is untouched.
    j = avatar.joint_names.index("rightUpperArm_rz")
    room, events, last = swaps_of_a_moving_room(avatar, wire)
    assert [e.joined for e in events] == [(1,), (2,), (3,), (4,), ()]
    assert events[-1].left == (3,)
    for e in events[1:]:
        stay = set(e.before) & set(e.after)
        assert 1 in stay
        for pid in stay:
            np.testing.assert_array_equal(e.after[pid][0], e.before[pid][0])  # qpos, exact
            np.testing.assert_array_equal(e.after[pid][1], e.before[pid][1])  # qvel
        assert abs(e.before[1][1][j]) > 1e-3  # the arm was moving
    assert [b.player_id for b in last.bodies] == [1, 2, 4]
    # measured, not bounded here (a benchmark figure): the worst tick during the changes
    late = room.info()["join_lateness_max_steps"]
    assert math.isfinite(late) and late == room.metrics.join_lateness_steps
    assert room.info()["join_ticks"] > 0  # over the ticks that ran during the changes


def test_swapped_out_models_are_freed_while_the_room_runs(avatar: AvatarModel, wire) -> None:
    # the physics thread hands each replaced model and data to the background thread,
    # which drops them while the room sleeps: nothing may keep them alive
    room = Room("free", Scene())
    old: list[weakref.ref[object]] = []

    async def scenario() -> None:
        room.start()
        try:
            for k in range(3):
                old.append(await wire.on_tick(room, lambda sim: weakref.ref(sim.room)))
                await room.join(f"p{k}", avatar, Method.PLIANT, "full")
            await wire.until(lambda: all(r() is None for r in old), what="the old models freed")
        finally:
            room.stop()

    wire.run(scenario())
    assert len(room.sim.entries) == 3


def test_concurrent_joins_take_different_places(avatar: AvatarModel, wire) -> None:
    room = Room("places", Scene(), spawns=[Placement(2.0 * k, 0.0) for k in range(6)])

    async def scenario() -> None:
        room.start()
        try:
            await asyncio.gather(
                *(room.join(f"p{k}", avatar, Method.PLIANT, "full") for k in range(4))
            )
        finally:
            room.stop()

    wire.run(scenario())
    places = sorted(e.placement.x for e in room.sim.entries)
    assert places == [0.0, 2.0, 4.0, 6.0]
    assert room.metrics.players == 4


def test_a_full_room_refuses(server, new_room, hello, wire) -> None:
    new_room("full", max_players=1)

    async def scenario() -> Refuse:
        a = await wire.Peer.open(server.ws_url("full"))
        await a.join(hello("ada"))
        b = await wire.Peer.open(server.ws_url("full"))
        await b.send(hello("bob"))
        refused = await b.next(Refuse)
        for p in (a, b):
            await p.leave()
        return refused

    assert wire.run(scenario()).code == "room_full"


def test_bye_leaves_at_once(server, http, new_room, hello, wire) -> None:
    room = new_room("bye")

    async def scenario() -> None:
        a = await wire.Peer.open(server.ws_url("bye"))
        w = await a.join(hello("ada"))
        assert [p["id"] for p in http.get("/rooms/bye").json()["players"]] == [w.player_id]
        assert w.player_id in room.sim.room.avatars
        await a.leave()
        await wire.until(lambda: not room.players, what="the player to leave")
        await wire.until(lambda: w.player_id not in room.sim.room.avatars, what="the avatar")

    wire.run(scenario())
    assert http.get("/rooms/bye").json()["players"] == []


def test_a_token_room_needs_a_token_issued_under_the_admin_key(
    server, http, admin, new_room, hello, wire
) -> None:
    new_room("vip", require_token=True)
    assert http.post("/rooms/vip/tokens", json={"player_name": "ada"}).status_code == 401
    wrong = {"X-Admin-Key": "not-the-admin-key"}
    assert (
        http.post("/rooms/vip/tokens", json={"player_name": "ada"}, headers=wrong).status_code
        == 401
    )
    r = http.post("/rooms/vip/tokens", json={"player_name": "ada"}, headers=admin)
    assert r.status_code == 201
    token = r.json()["token"]
    assert r.json()["player_name"] == "ada"

    async def attempt(h: Hello) -> Welcome | Refuse:
        peer = await wire.Peer.open(server.ws_url("vip"))
        await peer.send(h)
        reply = await peer.next(Welcome, Refuse)
        await peer.leave()
        return reply

    async def scenario() -> list[Welcome | Refuse]:
        return [
            await attempt(hello("ada")),  # no token
            await attempt(hello("ada", token="x" * 32)),  # a made-up one
            await attempt(hello("bob", token=token)),  # someone else's
            await attempt(hello("ada", mode="spectator")),  # watching needs one too
            await attempt(hello("ada", token=token)),  # the right one
            await attempt(hello("ada", token=token, mode="spectator")),
        ]

    *refusals, good, watching = wire.run(scenario())
    for refused in refusals:
        assert isinstance(refused, Refuse) and refused.code == "bad_token"
    assert isinstance(good, Welcome) and good.player_id > 0
    assert isinstance(watching, Welcome) and watching.player_id == 0
    assert http.get("/rooms/vip").json()["require_token"] is True


def test_join_tokens_expire_and_can_be_revoked(server, http, admin, new_room, hello, wire) -> None:
    new_room("guarded", require_token=True)

    def issue(**body: object) -> str:
        r = http.post("/rooms/guarded/tokens", json={"player_name": "ada", **body}, headers=admin)
        assert r.status_code == 201, r.text
        return str(r.json()["token"])

    short, kept, withdrawn = issue(ttl_s=0.3), issue(ttl_s=60.0), issue()
    assert (
        http.post(
            "/rooms/guarded/tokens", json={"player_name": "ada", "ttl_s": -1}, headers=admin
        ).status_code
        == 422
    )  # a lifetime must be positive
    # revoking needs the admin key, and names a token the room knows
    assert http.delete(f"/rooms/guarded/tokens/{withdrawn}").status_code == 401
    assert http.delete(f"/rooms/guarded/tokens/{withdrawn}", headers=admin).status_code == 204
    assert http.delete(f"/rooms/guarded/tokens/{withdrawn}", headers=admin).status_code == 404
    assert http.delete(f"/rooms/nowhere/tokens/{kept}", headers=admin).status_code == 404

    async def attempt(token: str) -> Welcome | Refuse:
        peer = await wire.Peer.open(server.ws_url("guarded"))
        await peer.send(hello("ada", token=token, mode="spectator"))
        reply = await peer.next(Welcome, Refuse)
        await peer.leave()
        return reply

    async def scenario() -> list[Welcome | Refuse]:
        await asyncio.sleep(0.4)  # the short one has expired
        return [await attempt(short), await attempt(withdrawn), await attempt(kept)]

    expired, revoked, good = wire.run(scenario())
    assert isinstance(expired, Refuse) and expired.code == "bad_token"
    assert isinstance(revoked, Refuse) and revoked.code == "bad_token"
    assert isinstance(good, Welcome)


def test_a_dropped_player_can_resume_then_is_removed_after_resume_s(
    server, http, new_room, hello, wire
) -> None:
    room = new_room("resume", resume_s=1.0)

    def connected() -> list[bool]:
        return [p["connected"] for p in http.get("/rooms/resume").json()["players"]]

    async def scenario() -> None:
        a = await wire.Peer.open(server.ws_url("resume"))
        w = await a.join(hello("ada"))
        a.abort()  # no Bye, no closing handshake
        await wire.until(lambda: connected() == [False], what="the drop to be noticed")
        assert w.player_id in room.sim.room.avatars  # the avatar waits
        b = await wire.Peer.open(server.ws_url("resume"))
        again = await b.join(hello("ada", resume_id=w.resume_id))
        assert again.player_id == w.player_id and again.resume_id == w.resume_id
        assert connected() == [True]
        first = await b.next(Snapshot)
        assert first.full and [x.player_id for x in first.bodies] == [w.player_id]
        # a stale resume_id: refused
        c = await wire.Peer.open(server.ws_url("resume"))
        await c.send(hello("ada", resume_id="no-such-id"))
        assert (await c.next(Refuse)).code == "bad_resume"
        # dropped again, and nobody comes back: gone after resume_s
        b.abort()
        await wire.until(lambda: connected() == [False], what="the second drop")
        dropped = time.monotonic()
        await wire.until(lambda: connected() == [], timeout=5.0, what="the avatar to expire")
        assert time.monotonic() - dropped > room.config.resume_s - 0.1  # not before resume_s
        assert w.player_id not in room.sim.room.avatars
        d = await wire.Peer.open(server.ws_url("resume"))
        await d.send(hello("ada", resume_id=w.resume_id))
        assert (await d.next(Refuse)).code == "bad_resume"

    wire.run(scenario())


def test_a_resume_takes_over_from_a_connection_not_yet_seen_dead(
    server, http, new_room, hello, wire
) -> None:
    room = new_room("takeover", resume_s=30.0)

    async def scenario() -> None:
        old = await wire.Peer.open(server.ws_url("takeover"))
        w = await old.join(hello("ada"))
        new = await wire.Peer.open(server.ws_url("takeover"))
        again = await new.join(hello("ada", resume_id=w.resume_id))
        assert again.player_id == w.player_id
        bye = await old.next(Bye)
        assert "resumed" in bye.reason
        await old.closed()
        hub = server.server.hubs["takeover"]
        await wire.until(lambda: len(hub.sessions) == 1, what="the old session to end")
        # ... and its end did not mark the player dropped
        info = http.get("/rooms/takeover").json()["players"]
        assert [(p["id"], p["connected"]) for p in info] == [(w.player_id, True)]
        await new.leave()
        await wire.until(lambda: not room.players, what="the Bye to remove the player")

    wire.run(scenario())


def test_a_thin_client_sends_targets_and_the_server_tracks_them(
    server, new_room, hello, wire, avatar: AvatarModel
) -> None:
    room = new_room("thin")
    j = avatar.joint_names.index("rightUpperArm_rz")

    async def scenario() -> float:
        peer = await wire.Peer.open(server.ws_url("thin"))
        w = await peer.join(hello("ada", mode="thin"))
        targets = np.zeros((10, avatar.nv))
        targets[:, j] = 1.0
        step = w.server_step

        async def reached() -> bool:
            nonlocal step
            await peer.send(Upstream(step, targets, np.ones(10)))
            step += 10
            angle = await wire.on_tick(room, lambda sim: float(sim.qpos(w.player_id)[j]))
            return abs(angle - 1.0) < 0.05

        await wire.until(reached, timeout=5.0, what="the arm to reach its target")
        angle = await wire.on_tick(room, lambda sim: float(sim.qpos(w.player_id)[j]))
        await peer.leave()
        return angle

    assert wire.run(scenario()) == pytest.approx(1.0, abs=0.05)


def test_tick_listeners_see_every_tick_on_its_schedule(wire) -> None:
    room = Room("ticks", Scene())
    seen: list[TickEvent] = []
    remove = room.on_tick(seen.append)
    room.start()
    try:
        wire.run(wire.until(lambda: len(seen) >= 50, what="50 ticks"))
        remove()
        n = len(seen)
        time.sleep(0.05)
        assert len(seen) <= n + 1  # removed (one may have been under way)
    finally:
        room.stop()
    ticks = [e.tick for e in seen]
    assert ticks == list(range(ticks[0], ticks[0] + len(ticks)))  # consecutive
    h = room.config.timestep
    for a, b in itertools.pairwise(seen):
        assert b.deadline == pytest.approx(a.deadline + h) or b.deadline >= a.end  # a restart
        assert a.start <= a.end <= b.start
    assert all(e.lateness == e.start - e.deadline for e in seen)
