"""Rooms: joins and leaves that disturb nobody and do not stall the tick, places, join
tokens, leaving, dropping and resuming."""

from __future__ import annotations

import asyncio
import itertools
import math
import time
import weakref
from dataclasses import dataclass

import numpy as np
import pytest

from pliant.server.command import Command
from pliant.server.room import Room
from pliant.server.ticker import Tick
from pliant.shared.avatar import AvatarModel
from pliant.shared.config import Method
from pliant.shared.protocol import Bye, Hello, Refuse, Snapshot, Upstream, Welcome
from pliant.shared.room.model import Placement
from pliant.shared.room.scene import Scene


@dataclass
class Swap:
    """A membership change seen through the room ticker's hooks: who was in the room and
    their (qpos, qvel) just before and just after it."""

    tick: int  # the simulation's tick at the swap
    before: dict[int, tuple[np.ndarray, np.ndarray]]
    after: dict[int, tuple[np.ndarray, np.ndarray]]

    @property
    def joined(self) -> tuple[int, ...]:
        return tuple(sorted(set(self.after) - set(self.before)))

    @property
    def left(self) -> tuple[int, ...]:
        return tuple(sorted(set(self.before) - set(self.after)))


def _states(sim) -> dict[int, tuple[np.ndarray, np.ndarray]]:
    return {pid: (sim.qpos(pid), sim.qvel(pid)) for pid in sim.room.avatars}


def watch_swaps(room: Room) -> list[Swap]:
    """Every swap the physics thread makes: the state after each tick is kept, and a
    before_tick hook (after the room's own, which installs changes) compares."""
    swaps: list[Swap] = []
    last: list = [room.sim.room, _states(room.sim)]

    def after_tick(t: Tick) -> None:
        last[:] = [room.sim.room, _states(room.sim)]

    def before_step(index: int) -> None:
        if room.sim.room is not last[0]:
            swaps.append(Swap(room.sim.tick, last[1], _states(room.sim)))
            last[:] = [room.sim.room, _states(room.sim)]

    room.ticker.before_tick.add(before_step)
    room.ticker.after_tick.add(after_tick)
    return swaps


def swaps_of_a_moving_room(avatar: AvatarModel, wire) -> tuple[Room, list[Swap], Snapshot]:
    """Player 1 swings an arm while three players join and one leaves.

    -> the room (stopped), the swaps as the physics thread made them, the last snapshot."""
    room = Room("swaps", Scene.builtin("paper"))
    snapshots: list[Snapshot] = []
    events = watch_swaps(room)
    room.on_snapshot(snapshots.append)
    j = avatar.joint_names.index("rightUpperArm_rz")

    def swing(index: int) -> None:  # back and forth every tick: it is moving at each swap
        sim = room.sim
        if 1 in sim.room.avatars:
            target = np.zeros(avatar.nv)
            target[j] = -1.0 if sim.qpos(1)[j] > 0.25 else 1.5
            sim.set_command(1, Command.check(avatar, target))

    async def scenario() -> None:
        room.start()
        try:
            first = await room.join("ada", avatar, Method.PD_STRONG, "full")
            assert first.player_id == 1
            await wire.until(lambda: room.tick > 20, what="some ticks")
            room.ticker.before_tick.add(swing)
            others = []
            for _ in range(3):
                others.append(await room.join(f"p{len(others)}", avatar, Method.PLIANT, "full"))
            await room.leave(others[1].player_id)
            await wire.until(  # the leave's swap seen (its hook may trail the leave), then a
                # snapshot after it
                lambda: (
                    len(events) == 5 and len(snapshots) > 0 and snapshots[-1].tick > events[-1].tick
                )
            )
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
    assert [e.left for e in events] == [(), (), (), (), (3,)]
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


def test_a_join_returns_after_its_swap_tick_has_stepped(avatar: AvatarModel, wire) -> None:
    # the physics thread wakes the joiner at the end of the swap's tick, not inside it (a
    # woken asyncio side took the GIL from that tick's step); the avatar is in the
    # simulation and has been stepped once when `join` returns
    room = Room("woken", Scene())
    swapped: list[int] = []

    def seen(index: int) -> None:  # after the room's own before_tick: its swaps made
        if 2 in room.sim.room.avatars and not swapped:
            swapped.append(room.sim.tick)
            time.sleep(0.1)  # a slow tick: a joiner woken inside it would return now

    room.ticker.before_tick.add(seen)

    async def scenario() -> None:
        room.start()
        try:
            await room.join("ada", avatar, Method.PLIANT, "full")
            await wire.until(lambda: room.tick > 10, what="some ticks")
            p = await room.join("bea", avatar, Method.PLIANT, "full")
            assert p.player_id == 2
            assert swapped and room.tick > swapped[0], (room.tick, swapped)
        finally:
            room.stop()

    wire.run(scenario())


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


def test_the_room_lists_which_avatars_are_ghosts(avatar: AvatarModel, wire) -> None:
    # 0.9 m side by side: the second avatar's rest pose reaches into the first's
    room = Room("side", Scene(), spawns=[Placement(0.0, 0.0), Placement(0.0, 0.9)])

    async def scenario() -> dict[str, bool]:
        room.start()
        try:
            for name in ("ada", "bob"):
                await room.join(name, avatar, Method.PLIANT, "full")
            return {p["name"]: p["ghost"] for p in room.info()["players"]}
        finally:
            room.stop()

    assert wire.run(scenario()) == {"ada": False, "bob": True}


def test_a_full_room_refuses(server, new_room, hello, wire) -> None:
    new_room("full", max_players=1)

    async def scenario() -> Refuse:
        a = await wire.Peer.open(server.ws_url("full"))
        await a.join(hello("ada"), timeout=60)  # the server's first: it builds the avatar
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
        await wire.until(lambda: connected() == [], timeout=30, what="the avatar to expire")
        assert time.monotonic() - dropped > room.config.resume_s - 0.1  # not before resume_s
        await wire.until(lambda: w.player_id not in room.sim.room.avatars, what="its removal")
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


def test_the_room_ticks_on_its_schedule(wire) -> None:
    room = Room("ticks", Scene())
    seen: list[Tick] = []
    remove = room.ticker.after_tick.add(seen.append)
    room.start()
    try:
        wire.run(wire.until(lambda: len(seen) >= 50, what="50 ticks"))
        remove()
        n = len(seen)
        wire.run(wire.until(lambda: room.tick > seen[-1].index + 10, what="more ticks"))
        assert len(seen) <= n + 1  # removed (one may have been under way)
    finally:
        room.stop()
    ticks = [e.index for e in seen]
    assert ticks == list(range(ticks[0], ticks[0] + len(ticks)))  # consecutive
    h = room.config.timestep
    for a, b in itertools.pairwise(seen):
        assert b.deadline == pytest.approx(a.deadline + h) or b.deadline >= a.end  # a restart
        assert a.start <= a.stepped <= a.end <= b.start
    assert room.metrics.tick_seconds.n >= len(seen)  # the room's own metrics saw them


def test_a_room_whose_physics_fails_is_closed_and_the_others_keep_running(
    server, http, new_room, hello, wire, caplog
) -> None:
    sick, well = new_room("failing"), new_room("well")

    def fault(t: Tick) -> None:  # a fault injected where the physics thread runs
        raise RuntimeError("an injected fault")

    async def scenario() -> tuple[Refuse, int]:
        a = await wire.Peer.open(server.ws_url("well"))
        await a.join(hello("ada"), timeout=60)
        inside = await wire.Peer.open(server.ws_url("failing"))
        await inside.join(hello("eve"), timeout=60)
        sick.ticker.after_tick.add(fault)
        await wire.until(lambda: not sick.running, timeout=30, what="the failing room to close")
        assert "stopped" in (await inside.next(Bye, timeout=30)).reason  # told, and closed
        await inside.closed(timeout=30)
        ticked = well.tick
        await wire.until(lambda: well.tick > ticked + 20, timeout=30, what="the other room")
        b = await wire.Peer.open(server.ws_url("failing"))
        await b.send(hello("bob"))
        refused = await b.next(Refuse, timeout=30)
        await a.next(Snapshot, timeout=30)  # the other room's player is still served
        await a.leave()
        return refused, ticked

    with caplog.at_level("ERROR", logger="pliant.room"):
        refused, _ = wire.run(scenario())
    assert refused.code == "server_error" and "stopped" in refused.message
    lines = [r for r in caplog.records if r.name == "pliant.room" and "failing" in r.getMessage()]
    assert len(lines) == 1 and "an injected fault" in lines[0].getMessage()
    assert isinstance(sick.error, RuntimeError) and well.error is None
    page = http.get("/metrics").text
    assert wire.metric(page, "pliant_physics_failures_total", "failing") == 1
    assert wire.metric(page, "pliant_physics_failures_total", "well") == 0
    health = http.get("/healthz")
    assert health.status_code == 503 and "failing" in health.json()["detail"]
    assert "well" not in health.json()["detail"]
