"""The snapshot fan-out (server/hub.py): each player's connection gets the others as coarse
as their distance allows, a spectator everything at full steps, over real websockets."""

from __future__ import annotations

from typing import Any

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
