"""Everything a client may send wrong, one test each, against a real server.

In each, an offender and a bystander share a room: the offender gets an Error with the
right code (or is cut off), the room keeps ticking, the bystander's avatar does not move
by a hair (idle avatars stand still, so its qpos must stay as it was) and the bystander
receives snapshots and nothing else.
"""

from __future__ import annotations

import asyncio
import math
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

import msgpack
import numpy as np
import pytest

from pliant.server.command import Command
from pliant.server.room import Room
from pliant.server.simulation import MAX_SPEED
from pliant.shared.avatar import AvatarModel
from pliant.shared.errors import ProtocolError
from pliant.shared.protocol import (
    Bye,
    Error,
    Ping,
    PlayoutStatus,
    Pong,
    Refuse,
    Snapshot,
    Upstream,
    Welcome,
    encode,
)

ROOM = "bad"


@pytest.fixture(scope="module")
def room(server, http, admin) -> Iterator[Room]:
    r = http.post(
        "/rooms", json={"name": ROOM, "scene": "empty", "config": {"resume_s": 0.2}}, headers=admin
    )
    assert r.status_code == 201, r.text
    yield server.server.hubs[ROOM].room
    http.delete(f"/rooms/{ROOM}", headers=admin)


@dataclass
class Pair:
    offender: Any  # Peer
    bystander: Any  # Peer
    me: Welcome  # the offender's
    other: Welcome  # the bystander's
    before: tuple[int, np.ndarray]  # (tick, bystander's qpos)


async def pair(server, room: Room, hello, wire, mode: str = "full") -> Pair:
    bystander = await wire.Peer.open(server.ws_url(ROOM))
    other = await bystander.join(hello("bystander"))
    offender = await wire.Peer.open(server.ws_url(ROOM))
    me = await offender.join(hello("offender", mode=mode))
    await bystander.next(Snapshot)
    bystander.drain()
    bystander.seen.clear()  # from here on it should hear snapshots only
    pid = other.player_id
    before = await wire.on_tick(room, lambda sim: (sim.tick, sim.qpos(pid)))
    return Pair(offender, bystander, me, other, before)


async def undisturbed(p: Pair, room: Room, wire) -> None:
    """The room ticks on; the bystander stood still and heard nothing of it."""
    pid = p.other.player_id
    tick = p.before[0]
    # two snapshots later the bystander would have had anything that was coming to it
    await wire.until(lambda: room.tick > tick + 40, what="the room to tick on")
    await p.bystander.next(Snapshot)
    await p.bystander.next(Snapshot)
    now, qpos = await wire.on_tick(room, lambda sim: (sim.tick, sim.qpos(pid)))
    assert now > tick
    np.testing.assert_allclose(qpos, p.before[1], rtol=0, atol=1e-9)
    heard = [type(x).__name__ for x in p.bystander.seen if not isinstance(x, Snapshot)]
    assert heard == [], heard
    assert room.running and pid in room.sim.room.avatars


async def still_open(peer, wire) -> None:
    """The offender's connection works on: a Ping is answered."""
    await peer.send(Ping(1.5))
    assert (await peer.next(Pong)).client_time == 1.5


def zeros(avatar: AvatarModel, n: int = 10) -> tuple[np.ndarray, np.ndarray]:
    return np.zeros((n, avatar.nv)), np.ones(n)


def test_a_malformed_frame_gets_malformed(server, room, hello, wire) -> None:
    async def scenario() -> None:
        p = await pair(server, room, hello, wire)
        for frame in (b"\xc1", b"\x93\x01\x02", b"not msgpack at all \xff\xfe"):
            await p.offender.send(frame)
            err = await p.offender.next(Error)
            assert err.code == "malformed", err
        # an Upstream whose Rice block is cut short
        t, k = zeros(room.sim.room.avatars[p.me.player_id].entry.avatar)
        frame = msgpack.unpackb(wire.upstream_frame(0, t, k, t))
        frame["targets"] = frame["targets"][:3]
        await p.offender.send(msgpack.packb(frame))
        assert (await p.offender.next(Error)).code == "malformed"
        await still_open(p.offender, wire)
        await undisturbed(p, room, wire)

    wire.run(scenario())


def test_an_unknown_field_such_as_a_player_id_gets_malformed(
    server, room, hello, wire, avatar
) -> None:
    async def scenario() -> None:
        p = await pair(server, room, hello, wire)
        t, k = zeros(avatar)
        # there is no field to address another player's avatar: adding one is an error
        frame = wire.upstream_frame(0, t + 0.5, k, t, player_id=p.other.player_id)
        await p.offender.send(frame)
        err = await p.offender.next(Error)
        assert err.code == "malformed" and "player_id" in err.message
        await undisturbed(p, room, wire)

    wire.run(scenario())


def test_a_wrong_type_gets_bad_type(server, room, hello, wire, avatar) -> None:
    async def scenario() -> None:
        p = await pair(server, room, hello, wire)
        t, k = zeros(avatar)
        bad = [
            msgpack.packb({"t": "Teleport", "v": 3, "player_id": 1}),  # no such message
            msgpack.packb({"t": 7, "v": 3}),
            wire.upstream_frame(0, t, k, t, first_step="zero"),  # a field of the wrong type
            wire.upstream_frame(0, t, k, t, targets=[1.0, 2.0]),  # a list, not a bin
            msgpack.packb({"t": "Ping", "v": 3, "client_time": "noon"}),
        ]
        for frame in bad:
            await p.offender.send(frame)
            err = await p.offender.next(Error)
            assert err.code == "bad_type", err
        await still_open(p.offender, wire)
        await undisturbed(p, room, wire)

    wire.run(scenario())


def test_targets_for_another_number_of_dofs_get_bad_shape(
    server, room, hello, wire, avatar: AvatarModel
) -> None:
    nv = avatar.nv

    async def scenario() -> None:
        p = await pair(server, room, hello, wire)
        mine = p.me.player_id
        start = await wire.on_tick(room, lambda sim: sim.qpos(mine))
        for nq, ntau in ((nv - 1, nv - 1), (nv + 5, nv + 5), (nv, nv - 2), (3, 3)):
            targets = np.full((10, nq), 0.3)
            await p.offender.send(Upstream(0, targets, np.ones(10), np.zeros((10, ntau))))
            err = await p.offender.next(Error)
            assert err.code == "bad_shape" and str(nv) in err.message, err
        # a frame whose bin does not hold what n and nq say
        t, k = zeros(avatar)
        frame = wire.upstream_frame(0, t, k, t, nq=nv + 1)
        await p.offender.send(frame)
        assert (await p.offender.next(Error)).code in ("bad_shape", "malformed")
        # a full-mode connection sends torques
        await p.offender.send(wire.upstream_frame(0, t, k, None))
        assert (await p.offender.next(Error)).code == "bad_shape"
        await still_open(p.offender, wire)
        await undisturbed(p, room, wire)
        # and the offender's own avatar did not take any of it either
        now = await wire.on_tick(room, lambda sim: sim.qpos(mine))
        np.testing.assert_allclose(now, start, atol=1e-9)

    wire.run(scenario())


def test_torques_in_thin_mode_get_bad_shape(server, room, hello, wire, avatar) -> None:
    async def scenario() -> None:
        p = await pair(server, room, hello, wire, mode="thin")
        t, k = zeros(avatar)
        await p.offender.send(wire.upstream_frame(0, t, k, t))
        err = await p.offender.next(Error)
        assert err.code == "bad_shape" and "thin" in err.message
        await undisturbed(p, room, wire)

    wire.run(scenario())


def test_nan_and_infinity_cannot_be_sent_and_out_of_range_torques_are_refused(
    server, room, hello, wire, avatar: AvatarModel
) -> None:
    t, k = zeros(avatar)
    nan = t.copy()
    nan[3, 7] = math.nan
    # Upstream arrays are fixed point on the wire: a NaN torque cannot even be built ...
    with pytest.raises(ProtocolError) as built:
        Upstream(0, t, k, nan)
    assert built.value.code == "not_finite"
    with pytest.raises(ProtocolError) as inf:
        Upstream(0, t, k, np.full_like(t, math.inf))
    assert inf.value.code == "not_finite"

    async def scenario() -> None:
        p = await pair(server, room, hello, wire)
        # ... where floats are on the wire, NaN and infinity are refused ...
        for value in (math.nan, math.inf, -math.inf):
            await p.offender.send(msgpack.packb({"t": "Ping", "v": 3, "client_time": value}))
            assert (await p.offender.next(Error)).code == "not_finite"
        # ... and a torque beyond the fixed-point range (a residual that overflows) too
        frame = msgpack.unpackb(wire.upstream_frame(0, t, k, t))
        q = np.zeros(10 * avatar.nv, dtype=np.int64)
        q[7] = 1 << 25
        frame["torques"] = wire.rice_block(q)
        await p.offender.send(msgpack.packb(frame))
        assert (await p.offender.next(Error)).code == "out_of_range"
        await still_open(p.offender, wire)
        await undisturbed(p, room, wire)

    wire.run(scenario())


def test_k_stiff_out_of_range_gets_out_of_range(server, room, hello, wire, avatar) -> None:
    async def scenario() -> None:
        p = await pair(server, room, hello, wire)
        t, _ = zeros(avatar)
        for k in (0.5, 9.5, 40.0, -1.0):
            await p.offender.send(wire.upstream_frame(0, t, np.full(10, k), t))
            err = await p.offender.next(Error)
            assert err.code == "out_of_range" and "k_stiff" in err.message, err
        await still_open(p.offender, wire)
        await undisturbed(p, room, wire)

    wire.run(scenario())


def test_huge_torques_are_clamped_to_the_avatars_limits(
    server, room, hello, wire, avatar: AvatarModel
) -> None:
    j = avatar.joint_names.index("rightUpperArm_rz")
    limit = avatar.torque_limit
    # (status, applied generalised force, qvel, qpos) of the offender's avatar, sampled
    samples: list[tuple[Any, np.ndarray, np.ndarray, np.ndarray]] = []

    async def scenario() -> None:
        p = await pair(server, room, hello, wire)
        pid = p.me.player_id

        def sample(sim) -> None:
            applied = sim.data.qfrc_applied[sim.index(pid).dofs].copy()
            samples.append((room.players[pid].status, applied, sim.qvel(pid), sim.qpos(pid)))

        torques = np.zeros((10, avatar.nv))
        torques[:, j] = 1e6  # more than a hundred times the shoulder's limit
        torques[:, j + 1] = -1e6

        async def stream() -> None:  # a client's pace: 10 records every 20 ms, on its clock
            loop = asyncio.get_running_loop()
            t0, k = loop.time(), -1
            while True:  # a late loop skips ahead (the jitter buffer drops what is too late)
                k = max(k + 1, int((loop.time() - t0) / 0.02))
                first = p.me.server_step + 10 * k
                await p.offender.send(Upstream(first, np.zeros_like(torques), np.ones(10), torques))
                await asyncio.sleep(0.02)

        streaming = asyncio.create_task(stream())
        try:

            async def enough() -> bool:
                await wire.on_tick(room, sample)
                return sum(s[0] is PlayoutStatus.PLAYING for s in samples) >= 10

            await wire.until(enough, timeout=10.0, what="ten samples of records playing")
        finally:
            streaming.cancel()
        await undisturbed(p, room, wire)

    wire.run(scenario())
    for status, applied, qvel, qpos in samples:
        assert np.all(np.abs(applied) <= limit + 1e-9)  # the clamp holds, always
        if status in (PlayoutStatus.PLAYING, PlayoutStatus.HOLDING):
            assert applied[j] == pytest.approx(limit[j])  # exactly at the limit
            assert applied[j + 1] == pytest.approx(-limit[j + 1])
        # bounded: the avatar is put back whenever it runs away (a step at the torque
        # limit can spin a light joint past MAX_SPEED: that step is retaken from the
        # reset, see server/simulation.py)
        assert np.all(np.isfinite(qvel)) and np.abs(qvel).max() <= MAX_SPEED
        lo, hi = avatar.limits
        assert np.all(np.isfinite(qpos)) and lo[j] - 0.2 <= qpos[j] <= hi[j] + 0.2


def test_an_oversized_frame_is_refused_and_a_giant_one_cut_off(server, room, hello, wire) -> None:
    async def scenario() -> None:
        p = await pair(server, room, hello, wire)
        await p.offender.send(b"\x00" * (300 * 1024))  # above the protocol's 256 KiB
        err = await p.offender.next(Error)
        assert err.code == "too_large" and "262144" in err.message
        await still_open(p.offender, wire)
        other = await wire.Peer.open(server.ws_url(ROOM))
        await other.join(hello("giant"))
        await other.send(b"\x00" * (2 * 1024 * 1024))  # above what uvicorn takes at all
        assert await other.closed() == 1009
        await undisturbed(p, room, wire)

    wire.run(scenario())


def test_a_flood_is_rate_limited_then_cut_off(server, room, hello, wire) -> None:
    async def scenario() -> None:
        p = await pair(server, room, hello, wire)
        frame = encode(Ping(0.0))

        async def flood() -> None:
            while True:  # bunches of 20: far above the limit even on a starved machine
                for _ in range(20):
                    await p.offender.ws.send(frame)
                await asyncio.sleep(0.001)

        flooding = asyncio.create_task(flood())
        try:
            # the events themselves are awaited (the scenario's deadline bounds them): how
            # soon the burst allowance is spent depends on how fast this machine floods
            err = await p.offender.next(Error, timeout=25.0)
            assert err.code == "rate_limited"
            bye = await p.offender.next(Bye, timeout=25.0)
            assert bye.reason.startswith("rate_limited")
            assert await p.offender.closed() == 1008
        finally:
            flooding.cancel()
        errors = [x for x in p.offender.seen if isinstance(x, Error)]
        assert [e.code for e in errors] == ["rate_limited"]  # said once, not per frame
        assert sum(isinstance(x, Pong) for x in p.offender.seen) > 50  # what fit was served
        await undisturbed(p, room, wire)

    wire.run(scenario())


def test_a_persistent_offender_is_cut_off(server, room, hello, wire, avatar) -> None:
    async def scenario() -> None:
        p = await pair(server, room, hello, wire)
        bad_shape = Upstream(0, np.zeros((10, 3)), np.ones(10), np.zeros((10, 3)))
        for i in range(10):  # malformed frames and wrong shapes alike
            await p.offender.send(b"\xc1" if i % 2 else bad_shape)
        bye = await p.offender.next(Bye)
        assert bye.reason.startswith("too_many_errors")
        assert await p.offender.closed() == 1008
        codes = [x.code for x in p.offender.seen if isinstance(x, Error)]
        assert codes == ["bad_shape", "malformed"] * 5  # each answered, the tenth closes
        await undisturbed(p, room, wire)

    wire.run(scenario())


def test_a_text_frame_is_an_error_not_a_crash(server, room, hello, wire) -> None:
    async def scenario() -> None:
        p = await pair(server, room, hello, wire)
        await p.offender.send('{"t": "Hello"}')
        err = await p.offender.next(Error)
        assert err.code == "malformed" and "text" in err.message
        await still_open(p.offender, wire)
        # before the handshake, the same is a refusal
        early = await wire.Peer.open(server.ws_url(ROOM))
        await early.send("hello?")
        assert (await early.next(Refuse)).code == "malformed"
        assert await early.closed() == 1000
        await undisturbed(p, room, wire)

    wire.run(scenario())


def test_messages_out_of_turn_are_unexpected(server, room, hello, wire, avatar) -> None:
    async def scenario() -> None:
        p = await pair(server, room, hello, wire)
        await p.offender.send(hello("again"))  # a second Hello
        assert (await p.offender.next(Error)).code == "unexpected"
        await p.offender.send(encode(Pong(1.0, 2.0)))  # the other direction
        assert (await p.offender.next(Error)).code == "unexpected"
        # Upstream before Hello: refused
        early = await wire.Peer.open(server.ws_url(ROOM))
        t, k = zeros(avatar)
        await early.send(wire.upstream_frame(0, t, k, t))
        assert (await early.next(Refuse)).code == "unexpected"
        await still_open(p.offender, wire)
        await undisturbed(p, room, wire)

    wire.run(scenario())


def test_a_client_moves_its_own_avatar_only(server, room, hello, wire, avatar) -> None:
    j = avatar.joint_names.index("rightUpperArm_rz")

    async def scenario() -> None:
        p = await pair(server, room, hello, wire)  # the "offender" here is a good mover
        mine = p.me.player_id
        start = await wire.on_tick(room, lambda sim: sim.qpos(mine))
        targets = np.zeros((10, avatar.nv))
        targets[:, j] = 1.0
        step = p.me.server_step

        async def moved() -> bool:
            nonlocal step
            await p.offender.send(Upstream(step, targets, np.ones(10), np.zeros_like(targets)))
            step += 10
            q = await wire.on_tick(room, lambda sim: sim.qpos(mine))
            return abs(q[j] - start[j]) > 0.3

        await wire.until(moved, what="the mover's arm to move")
        await undisturbed(p, room, wire)

    wire.run(scenario())


def test_a_first_record_on_top_of_someone_does_not_throw_them(
    server, room, hello, wire, avatar
) -> None:
    # the first record places an avatar at its performer's pose; one that would land
    # inside another player's avatar is not taken (it starts at rest in its own place
    # and its servos walk it over, through the physics, from 2 m away)
    async def scenario() -> None:
        p = await pair(server, room, hello, wire)
        mine, theirs = (room.sim.index(w.player_id).entry.placement for w in (p.me, p.other))
        onto = np.zeros((10, avatar.nv))
        onto[:, avatar.joint_names.index("hips_tx")] = theirs.x - mine.x  # both face +X
        onto[:, avatar.joint_names.index("hips_ty")] = theirs.y - mine.y
        await p.offender.send(Upstream(p.me.server_step, onto, np.ones(10), np.zeros_like(onto)))
        pid = p.me.player_id
        await wire.until(lambda: room.players[pid].placed, what="the first record to be played")
        q = await wire.on_tick(room, lambda sim: sim.qpos(pid))
        assert np.hypot(q[0], q[1]) < 0.5  # not teleported: near its own place
        await undisturbed(p, room, wire)

    wire.run(scenario())


def test_a_diverging_avatar_is_reset_alone_and_the_room_goes_on(
    server, http, room, hello, wire, avatar
) -> None:
    j = avatar.joint_names.index("rightUpperArm_rz")
    samples: list[tuple[int, float, float]] = []  # the bystander's shoulder at each snapshot

    async def scenario() -> tuple[int, int, int]:
        p = await pair(server, room, hello, wire)
        mover, broken = p.other.player_id, p.me.player_id

        def watch(snap: Snapshot) -> None:  # on the physics thread: exact, every snapshot
            if mover in room.sim.room.avatars:
                samples.append(
                    (snap.tick, float(room.sim.qpos(mover)[j]), float(room.sim.qvel(mover)[j]))
                )

        def swing(sim) -> None:  # the bystander swings its arm under its servo
            target = sim.qpos(mover)
            target[j] = 1.2
            sim.set_command(mover, Command.check(avatar, target))

        def blow_up(sim) -> int:
            sim.data.qvel[sim.index(broken).dofs.start + j] = math.nan
            return int(sim.tick)

        resets0 = wire.metric(http.get("/metrics").text, "pliant_avatar_resets_total", ROOM)
        unwatch = room.on_snapshot(watch)
        await wire.on_tick(room, swing)
        await wire.until(lambda: len(samples) > 10, what="the swing to start")
        at = await wire.on_tick(room, blow_up)
        await wire.until(lambda: samples[-1][0] > at + 100, what="the swing to go on")
        unwatch()
        state = await wire.on_tick(room, lambda sim: (sim.qpos(broken), sim.qvel(broken)))
        assert np.all(np.isfinite(state[0])) and np.all(np.abs(state[1]) < 1.0)
        await wire.until(
            lambda: (
                wire.metric(http.get("/metrics").text, "pliant_avatar_resets_total", ROOM) > resets0
            ),
            what="the reset to be counted",
        )
        return at, broken, room.sim.resets.get(mover, 0)

    at, broken, mover_resets = wire.run(scenario())
    assert mover_resets == 0 and room.sim.resets.get(broken, 0) >= 1
    ticks = np.array([s[0] for s in samples], dtype=float)
    angle = np.array([s[1] for s in samples])
    speed = np.array([s[2] for s in samples])
    assert np.ptp(angle) > 0.2  # it did swing
    # smooth through the reset: its speed changes per tick there as gently as just before
    # and after (a jolt would stand out by orders of magnitude)
    change = np.abs(np.diff(speed)) / np.diff(ticks)
    away = np.abs(ticks[1:] - at)
    near, around = away < 20, (away >= 20) & (away < 80)
    assert near.any() and around.any()
    assert change[near].max() <= 1.5 * change[around].max() + 1e-6
