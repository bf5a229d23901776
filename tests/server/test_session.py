"""One client must not hurt a room: a session against a real server over real websockets.

An avatar sent far outside the room is reset (and says who and why) while everyone keeps
their snapshots; a player who drops is gone after `resume_s`; a resume id is bound to the
player name and token that joined; a token admits one connection, and revoking it closes
that connection.
"""

from __future__ import annotations

import logging

import numpy as np

from pliant.shared.avatar import AvatarModel
from pliant.shared.config import Method
from pliant.shared.protocol import Bye, Refuse, Snapshot, Welcome

#: [s] how long an awaited event may take before the test calls it a hang: a guard, not
#: a guess of the event's time (a first join, its compile, took over 10 s at load 40)
WAIT_S = 120.0


def test_an_avatar_sent_out_of_the_room_is_reset_and_nobody_loses_snapshots(
    server, http, new_room, hello, wire, avatar: AvatarModel, caplog
) -> None:
    # A ONEWAY avatar is its targets; with 0 fractional bits a root target may be 2^24 m,
    # beyond what a snapshot can carry (16384 m): one such avatar used to black out every
    # client of the room for good, and its player never expired.
    room = new_room("away", resume_s=0.3)
    far = np.zeros((10, avatar.nv))
    far[:, avatar.joint_names.index("hips_tx")] = 20000.0  # [m]

    async def scenario() -> tuple[list[Snapshot], int]:
        bystander = await wire.Peer.open(server.ws_url("away"))
        await bystander.join(hello("bystander"), timeout=WAIT_S)
        offender = await wire.Peer.open(server.ws_url("away"))
        me = await offender.join(hello("offender", method="ONEWAY"), timeout=WAIT_S)
        pid = me.player_id
        assert room.players[pid].method is Method.ONEWAY  # the Hello's, checked on the wire
        frame = wire.upstream_frame(me.server_step, far, np.ones(10), far * 0, bits=(0, 4, 7, 8))
        await offender.send(frame)

        def resets() -> float:
            text = http.get("/metrics").text
            return sum(
                float(line.rsplit(" ", 1)[1])
                for line in text.splitlines()
                if line.startswith("pliant_avatar_resets_by_reason_total{")
                and 'room="away"' in line
                and 'reason="out_of_bounds"' in line
            )

        await wire.until(lambda: resets() > 0, timeout=WAIT_S, what="the reset to be counted")
        bystander.drain()
        later = [await bystander.next(Snapshot, timeout=WAIT_S) for _ in range(20)]
        offender.abort()  # and it drops without Bye: gone after resume_s
        await wire.until(lambda: pid not in room.players, timeout=WAIT_S, what="it to expire")
        await bystander.next(Snapshot, timeout=WAIT_S)
        assert [p["name"] for p in room.info()["players"]] == ["bystander"]
        await bystander.leave()
        return later, pid

    with caplog.at_level(logging.WARNING, logger="pliant.server"):
        later, pid = wire.run(scenario(), timeout=10 * WAIT_S)
    for snap in later:
        for bodies in snap.bodies:
            assert np.abs(bodies.positions).max() < 16384.0  # what 10 position bits carry
    assert any(b.player_id == pid for s in later for b in s.bodies)  # it is still shown
    said = [r.getMessage() for r in caplog.records if "reset" in r.getMessage()]
    assert any("'offender'" in m and "out_of_bounds" in m and str(pid) in m for m in said), said


def test_a_player_who_drops_without_bye_is_gone_after_resume_s(
    server, new_room, hello, wire
) -> None:
    room = new_room("gone", resume_s=0.3)

    async def scenario() -> Refuse:
        peer = await wire.Peer.open(server.ws_url("gone"))
        w = await peer.join(hello("ada"), timeout=WAIT_S)
        peer.abort()
        await wire.until(lambda: room.players == {}, timeout=WAIT_S, what="the player to expire")
        late = await wire.Peer.open(server.ws_url("gone"))
        await late.send(hello("ada", resume_id=w.resume_id))
        return await late.next(Refuse, Welcome)

    refused = wire.run(scenario())
    assert isinstance(refused, Refuse) and refused.code == "bad_resume"


def test_a_resume_id_alone_does_not_hand_over_an_avatar(server, new_room, hello, wire) -> None:
    new_room("steal")

    async def scenario() -> None:
        ada = await wire.Peer.open(server.ws_url("steal"))
        mine = await ada.join(hello("ada"), timeout=WAIT_S)
        thief = await wire.Peer.open(server.ws_url("steal"))
        await thief.send(hello("mallory", resume_id=mine.resume_id))
        refused = await thief.next(Refuse, Welcome)
        assert isinstance(refused, Refuse) and refused.code == "bad_resume", refused
        assert mine.resume_id not in refused.message
        # the owner was not kicked: it goes on receiving snapshots, and no Bye
        ada.drain()
        for _ in range(5):
            await ada.next(Snapshot)
        assert not any(isinstance(x, Bye) for x in ada.seen)
        # once the owner dropped, still nobody else may take the avatar ...
        ada.abort()
        again = await wire.Peer.open(server.ws_url("steal"))
        await again.send(hello("mallory", resume_id=mine.resume_id))
        assert (await again.next(Refuse, Welcome)).code == "bad_resume"
        # ... but its owner may
        back = await wire.Peer.open(server.ws_url("steal"))
        w = await back.join(hello("ada", resume_id=mine.resume_id), timeout=WAIT_S)
        assert w.player_id == mine.player_id
        await back.leave()

    wire.run(scenario())


def test_a_token_admits_one_connection_and_binds_the_resume(
    server, http, admin, new_room, hello, wire
) -> None:
    room = new_room("tokened", require_token=True, resume_s=30.0)

    def token(name: str) -> str:
        r = http.post("/rooms/tokened/tokens", json={"player_name": name}, headers=admin)
        assert r.status_code == 201, r.text
        return str(r.json()["token"])

    ada_token, mallory_token = token("ada"), token("mallory")

    async def scenario() -> None:
        ada = await wire.Peer.open(server.ws_url("tokened"))
        mine = await ada.join(hello("ada", token=ada_token), timeout=WAIT_S)
        # the same token on a second connection, while the first is in: refused
        twice = await wire.Peer.open(server.ws_url("tokened"))
        await twice.send(hello("ada", token=ada_token))
        refused = await twice.next(Refuse, Welcome)
        assert isinstance(refused, Refuse) and refused.code == "bad_token", refused
        assert "in use" in refused.message
        # a spectator on it too
        watcher = await wire.Peer.open(server.ws_url("tokened"))
        await watcher.send(hello("ada", token=ada_token, mode="spectator"))
        assert (await watcher.next(Refuse, Welcome)).code == "bad_token"
        # another player's own good token with ada's resume id: refused, ada not kicked
        thief = await wire.Peer.open(server.ws_url("tokened"))
        await thief.send(hello("mallory", token=mallory_token, resume_id=mine.resume_id))
        assert (await thief.next(Refuse, Welcome)).code == "bad_resume"
        ada.drain()
        await ada.next(Snapshot)
        assert not any(isinstance(x, Bye) for x in ada.seen)
        # ada's connection drops: her token still holds her waiting avatar ...
        ada.abort()
        await wire.until(
            lambda: not room.players[mine.player_id].connected, what="the drop to be seen"
        )
        fresh = await wire.Peer.open(server.ws_url("tokened"))
        await fresh.send(hello("ada", token=ada_token))
        assert (await fresh.next(Refuse, Welcome)).code == "bad_token"
        # ... which she takes back with token and resume id together
        back = await wire.Peer.open(server.ws_url("tokened"))
        w = await back.join(hello("ada", token=ada_token, resume_id=mine.resume_id), timeout=WAIT_S)
        assert w.player_id == mine.player_id
        await back.leave()
        # after her Bye the token is free again
        later = await wire.Peer.open(server.ws_url("tokened"))
        await later.join(hello("ada", token=ada_token), timeout=WAIT_S)
        await later.leave()

    wire.run(scenario())


def test_revoking_a_token_closes_the_connection_holding_it(
    server, http, admin, new_room, hello, wire
) -> None:
    room = new_room("revoked", require_token=True)
    r = http.post("/rooms/revoked/tokens", json={"player_name": "ada"}, headers=admin)
    token = r.json()["token"]

    async def scenario() -> tuple[Bye, int | None]:
        ada = await wire.Peer.open(server.ws_url("revoked"))
        await ada.join(hello("ada", token=token), timeout=WAIT_S)
        bob_token = http.post(
            "/rooms/revoked/tokens", json={"player_name": "bob"}, headers=admin
        ).json()["token"]
        bob = await wire.Peer.open(server.ws_url("revoked"))
        await bob.join(hello("bob", token=bob_token), timeout=WAIT_S)
        assert http.delete(f"/rooms/revoked/tokens/{token}", headers=admin).status_code == 204
        bye = await ada.next(Bye)
        code = await ada.closed()
        await wire.until(lambda: len(room.players) == 1, what="ada's avatar to leave")
        bob.drain()
        await bob.next(Snapshot)  # bob is not touched
        assert not any(isinstance(x, Bye) for x in bob.seen)
        await bob.leave()
        return bye, code

    bye, code = wire.run(scenario())
    assert bye.reason == "token revoked" and code == 1000
