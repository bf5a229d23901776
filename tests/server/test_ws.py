"""The WebSocket endpoint against a real server: handshake, refusals, snapshots, Ping."""

from __future__ import annotations

import asyncio
import time

import msgpack
import numpy as np
import numpy.typing as npt
import pytest

from pliant.shared.avatar import TIMESTEP, AvatarModel
from pliant.shared.errors import ProtocolError
from pliant.shared.protocol import (
    PROTOCOL_VERSION,
    Bye,
    Error,
    Hello,
    Ping,
    Pong,
    Refuse,
    Snapshot,
    Welcome,
    encode,
)


def test_hello_gets_a_welcome_with_the_avatar_the_server_built(
    server, new_room, hello, wire, avatar: AvatarModel
) -> None:
    room = new_room("hs")

    async def scenario() -> Welcome:
        peer = await wire.Peer.open(server.ws_url("hs"))
        await wire.until(lambda: room.tick > 0, what="the room to tick")
        w = await peer.join(hello("ada"))
        await peer.leave()
        return w

    w = wire.run(scenario())
    assert w.player_id >= 1 and len(w.resume_id) >= 16
    assert w.avatar_hash == avatar.hash  # the same description builds the same model
    assert w.avatar_mjcf == avatar.mjcf
    assert w.timestep == TIMESTEP == room.config.timestep
    assert tuple(w.joint_names) == tuple(avatar.joint_names)
    assert set(w.gains) == {"kp", "kv"}
    for values in w.gains.values():
        assert values.shape == (avatar.nv,) and np.all(values >= 0) and np.any(values > 0)
    np.testing.assert_array_equal(w.torque_limits, avatar.torque_limit)
    assert w.server_step > 0 and w.server_time > 0
    assert 0 <= w.server_time - w.server_step * TIMESTEP < 0.05  # read a tick or so apart
    assert w.snapshot_rate == room.config.snapshot_rate


def test_a_known_avatar_hash_is_enough_and_an_unknown_one_is_refused(
    server, new_room, hello, wire, avatar: AvatarModel
) -> None:
    new_room("hash")

    async def scenario() -> tuple[Welcome, Refuse]:
        first = await wire.Peer.open(server.ws_url("hash"))
        await first.join(hello("ada"))  # the server now knows the description
        second = await wire.Peer.open(server.ws_url("hash"))
        w = await second.join(Hello("bob", avatar_hash=avatar.hash))
        third = await wire.Peer.open(server.ws_url("hash"))
        await third.send(Hello("cy", avatar_hash="0" * 64))
        refused = await third.next(Refuse)
        for p in (first, second, third):
            await p.leave()
        return w, refused

    w, refused = wire.run(scenario())
    assert w.avatar_hash == avatar.hash
    assert refused.code == "unknown_avatar"


def test_a_version_mismatch_is_refused_clearly(server, new_room, hello, wire) -> None:
    new_room("ver")

    async def scenario() -> tuple[Refuse, int | None, Refuse]:
        # a Hello of the next protocol inside a frame of this one
        a = await wire.Peer.open(server.ws_url("ver"))
        await a.send(hello("ada", protocol_version=PROTOCOL_VERSION + 1))
        refused = await a.next(Refuse)
        code = await a.closed()
        # a frame of another version altogether
        b = await wire.Peer.open(server.ws_url("ver"))
        frame = msgpack.unpackb(encode(hello("bob")))
        frame["v"] = PROTOCOL_VERSION + 1
        await b.send(msgpack.packb(frame))
        other = await b.next(Refuse)
        await b.close()
        return refused, code, other

    refused, code, other = wire.run(scenario())
    assert refused.code == other.code == "version_mismatch"
    assert str(PROTOCOL_VERSION + 1) in refused.message
    assert str(PROTOCOL_VERSION) in refused.message
    assert "version" in other.message
    assert code == 1000


def test_an_unknown_room_is_refused(server, hello, wire) -> None:
    async def scenario() -> tuple[Refuse, int | None]:
        peer = await wire.Peer.open(server.ws_url("nowhere"))
        await peer.send(hello("ada"))
        refused = await peer.next(Refuse)
        return refused, await peer.closed()

    refused, code = wire.run(scenario())
    assert refused.code == "unknown_room"
    assert "nowhere" in refused.message and "/rooms" in refused.message
    assert code == 1000


def _bone(d: dict, name: str) -> dict:
    return next(b for b in d["bones"] if b["name"] == name)


def _set(name: str, key: str, value: object):
    def change(d: dict) -> None:
        _bone(d, name)[key] = value

    return change


#: (what is wrong, how to make it so, words the refusal must hold)
BAD_AVATARS = [
    ("no bones", lambda d: d.pop("bones"), ["lacks 'bones'"]),
    ("bones not a list", lambda d: d.__setitem__("bones", "no"), ["bones must be a list"]),
    ("a bone lacks its tail", lambda d: _bone(d, "head").pop("tail"), ["'head'", "'tail'"]),
    ("a hand 1e6 m away", _set("leftHand", "offset", [1e6, 0.0, 0.0]), ["'leftHand'", "offset"]),
    ("a hip 1 km up", _set("hips", "offset", [0.0, 0.0, 1e3]), ["'hips'", "play space"]),
    ("a shin 1e30 m long", _set("leftLowerLeg", "tail", [0, 0, -1e30]), ["'leftLowerLeg'"]),
    ("a foot pointing back", _set("rightFoot", "tail", [-0.5, 0, 0]), ["'rightFoot'", "forward"]),
    ("a hand of no length", _set("leftHand", "tail", [0, 0, 0]), ["'leftHand'", "shorter"]),
    ("a 1 kg avatar", lambda d: d.__setitem__("total_mass", 1.0), ["total_mass", "kg"]),
    ("a 1e6 kg avatar", lambda d: d.__setitem__("total_mass", 1e6), ["total_mass"]),
    ("a name that is a number", lambda d: d.__setitem__("name", 7), ["avatar name"]),
    ("a text offset", _set("chest", "offset", [0, "x", 0]), ["'chest'", "number"]),
]


@pytest.mark.parametrize(("what", "change", "words"), BAD_AVATARS, ids=[b[0] for b in BAD_AVATARS])
def test_a_bad_avatar_description_is_refused_in_words_naming_the_bone(
    server, new_room, hello, wire, avatar: AvatarModel, what, change, words
) -> None:
    # a description off the wire is checked before anything is built: offsets and sizes
    # within human ranges, a human mass; the refusal says what is wrong, not a traceback
    room = new_room("badav")
    description = avatar.description.to_dict()
    change(description)

    async def scenario() -> Refuse:
        peer = await wire.Peer.open(server.ws_url("badav"))
        await peer.send(Hello("ada", avatar=description))
        refused = await peer.next(Refuse, Welcome, timeout=10.0)
        await peer.close()
        return refused

    refused = wire.run(scenario())
    assert isinstance(refused, Refuse), f"{what}: welcomed"
    assert refused.code == "bad_avatar", refused
    for word in words:
        assert word in refused.message, refused.message
    for leak in ("KeyError", "TypeError", "ValueError", "Traceback", "Error("):
        assert leak not in refused.message, refused.message
    assert room.players == {}


def test_hello_without_a_method_joins_with_pliant(server, new_room, hello, wire) -> None:
    # docs/protocol.md: `method` defaults to PLIANT, so a Hello may leave it out
    room = new_room("nomethod")

    async def scenario() -> Welcome:
        frame = msgpack.unpackb(encode(hello("ada")))
        del frame["method"]
        peer = await wire.Peer.open(server.ws_url("nomethod"))
        await peer.send(msgpack.packb(frame))
        welcome = await peer.next(Welcome, Refuse, timeout=10.0)
        assert isinstance(welcome, Welcome), welcome
        [player] = room.info()["players"]
        await peer.leave()
        return player

    assert wire.run(scenario())["method"] == "PLIANT"


def test_a_repeated_key_is_refused(server, new_room, hello, wire, avatar) -> None:
    # msgpack allows a key twice, and a decoder keeps the last: a second "t" turned an
    # Upstream into a Hello. The protocol refuses a map that repeats a key.
    new_room("dupkey")

    async def scenario() -> tuple[Refuse, Error]:
        early = await wire.Peer.open(server.ws_url("dupkey"))
        body = msgpack.packb({"t": "Upstream", "v": 3})[1:]  # the pairs, without the header
        hello_map = msgpack.packb(dict(msgpack.unpackb(encode(hello("ada"))), t="Hello"))
        n = hello_map[0] - 0x80 + 2  # fixmap count: Hello's fields plus the two repeated
        await early.send(bytes([0xDE, 0, n]) + body + hello_map[1:])
        refused = await early.next(Refuse)
        peer = await wire.Peer.open(server.ws_url("dupkey"))
        await peer.join(hello("bob"))
        ping = msgpack.packb({"t": "Ping", "v": 3, "client_time": 1.0})
        await peer.send(bytes([0x84]) + ping[1:] + msgpack.packb({"client_time": 2.0})[1:])
        err = await peer.next(Error)
        await peer.leave()
        return refused, err

    refused, err = wire.run(scenario())
    assert refused.code == "malformed" and "repeats the key 't'" in refused.message
    assert err.code == "malformed" and "client_time" in err.message


def test_snapshots_come_at_the_configured_rate(server, new_room, hello, wire) -> None:
    room = new_room("rate", snapshot_rate=50.0)

    async def scenario() -> tuple[list[Snapshot], float]:
        peer = await wire.Peer.open(server.ws_url("rate"))
        await peer.join(hello("ada"))
        first = await peer.next(Snapshot)
        t0 = time.monotonic()
        snaps = [first]
        while len(snaps) < 41:
            snaps.append(await peer.next(Snapshot))
        wall = time.monotonic() - t0
        await peer.leave()
        return snaps, wall

    snaps, _ = wire.run(scenario())
    ticks = [s.tick for s in snaps]
    assert ticks == sorted(ticks) and len(set(ticks)) == len(ticks)
    # in simulated time: exactly every 1 / 50 s = 10 ticks (a loaded machine may skip some
    # for this reader, never leave the schedule: see `on_schedule`)
    assert on_schedule(np.array(ticks), 10.0)
    for s in snaps:
        assert abs(s.server_time - s.tick * room.config.timestep) < 1e-9
    # (the wall-clock rate is a benchmark figure: this machine is shared)


def test_the_rate_has_no_drift_when_it_does_not_divide_the_tick_rate(
    server, new_room, hello, wire
) -> None:
    new_room("rate60")  # 60 Hz against 500 Hz: every 8 or 9 ticks

    async def scenario() -> list[Snapshot]:
        peer = await wire.Peer.open(server.ws_url("rate60"))
        await peer.join(hello("ada"))
        snaps = [await peer.next(Snapshot) for _ in range(31)]
        await peer.leave()
        return snaps

    ticks = np.array([s.tick for s in wire.run(scenario())])
    assert on_schedule(ticks, 500 / 60)


def on_schedule(ticks: npt.NDArray[np.int64], period: float) -> bool:
    """Every gap between snapshots is a whole number of periods, within the one tick that
    rounding a period to ticks allows (8 or 9 ticks at 60 Hz), and the whole run is as many
    periods as its gaps say, within a tick (no drift). A whole number above one is a
    snapshot skipped for a reader that was behind (`server/hub.py`): on a loaded machine
    the test's own reader can be; the schedule itself must not move."""
    gaps = np.diff(ticks)
    periods = np.rint(gaps / period)
    if (periods < 1).any() or (np.abs(gaps - periods * period) > 1.0).any():
        return False
    return bool(abs((ticks[-1] - ticks[0]) - periods.sum() * period) <= 1.0)


def test_a_late_joiner_gets_the_full_state_first(server, new_room, hello, wire) -> None:
    new_room("late")

    async def scenario() -> tuple[list[int], Snapshot, Snapshot, int]:
        early = []
        for name in ("ada", "bob"):
            p = await wire.Peer.open(server.ws_url("late"))
            await p.join(hello(name))
            early.append(p)
        await early[0].next(Snapshot)
        await early[0].next(Snapshot)  # the stream of the early ones is delta-coded by now
        late = await wire.Peer.open(server.ws_url("late"))
        w = await late.join(hello("cy"))
        first = await late.next(Snapshot, ProtocolError)
        second = await late.next(Snapshot, ProtocolError)
        ids = [p.welcome.player_id for p in early]
        for p in (*early, late):
            await p.leave()
        return ids, first, second, w.player_id

    ids, first, second, me = wire.run(scenario())
    assert isinstance(first, Snapshot), first  # it decoded with an empty history
    assert first.full
    assert sorted(b.player_id for b in first.bodies) == sorted([*ids, me])
    assert isinstance(second, Snapshot) and not second.full
    assert second.tick > first.tick


def test_ping_gets_pong_with_the_server_time(server, new_room, hello, wire) -> None:
    room = new_room("ping")

    async def scenario() -> tuple[Pong, float, float]:
        peer = await wire.Peer.open(server.ws_url("ping"))
        await peer.join(hello("ada"))
        before = room.server_time
        await peer.send(Ping(12.25))
        pong = await peer.next(Pong, Error)
        after = room.server_time
        await peer.leave()
        return pong, before, after

    pong, before, after = wire.run(scenario())
    assert isinstance(pong, Pong)
    assert pong.client_time == 12.25
    assert before <= pong.server_time <= after


def test_a_spectator_watches_without_an_avatar(server, new_room, hello, wire) -> None:
    new_room("watch")

    async def scenario() -> tuple[Welcome, Snapshot, int, Error]:
        player = await wire.Peer.open(server.ws_url("watch"))
        w = await player.join(hello("ada"))
        spectator = await wire.Peer.open(server.ws_url("watch"))
        sw = await spectator.join(Hello("eve", mode="spectator"))
        snap = await spectator.next(Snapshot)
        await spectator.send(wire.upstream_frame(0, np.zeros((1, 3)), [1.0], np.zeros((1, 3))))
        err = await spectator.next(Error)
        for p in (player, spectator):
            await p.leave()
        return sw, snap, w.player_id, err

    sw, snap, pid, err = wire.run(scenario())
    assert sw.player_id == 0 and sw.avatar_mjcf == "" and len(sw.torque_limits) == 0
    assert snap.full and [b.player_id for b in snap.bodies] == [pid]
    assert err.code == "unexpected"


def test_a_connection_that_never_says_hello_is_closed(server, new_room, wire, monkeypatch) -> None:
    new_room("mute")
    monkeypatch.setattr("pliant.server.session.HELLO_TIMEOUT_S", 0.3)

    async def scenario() -> tuple[Refuse, int | None]:
        peer = await wire.Peer.open(server.ws_url("mute"))
        refused = await peer.next(Refuse, timeout=5.0)
        return refused, await peer.closed()

    refused, code = wire.run(scenario())
    assert refused.code == "unexpected" and "Hello" in refused.message
    assert code == 1000


def test_deleting_a_room_says_bye_to_its_players(
    server, http, admin, new_room, hello, wire
) -> None:
    new_room("doomed")

    async def scenario() -> tuple[Bye, int | None]:
        peer = await wire.Peer.open(server.ws_url("doomed"))
        await peer.join(hello("ada"))
        await peer.next(Snapshot)
        r = await asyncio.to_thread(http.delete, "/rooms/doomed", headers=admin)
        assert r.status_code == 204
        bye = await peer.next(Bye)
        return bye, await peer.closed()

    bye, code = wire.run(scenario())
    assert bye.reason == "room deleted"
    assert code == 1000
