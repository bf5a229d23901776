"""The REST API against a real server: rooms, admin key, geometry, health, OpenAPI; and a
real server process sent SIGTERM."""

from __future__ import annotations

import asyncio
import json
import signal
import socket
import subprocess
import sys
import time

import httpx

from pliant.server.app import BackgroundServer
from pliant.server.config import ServerConfig
from pliant.shared.protocol import Bye


def test_healthz(http: httpx.Client) -> None:
    r = http.get("/healthz")
    assert r.status_code == 200
    assert r.json()["status"] == "ok"


def test_create_list_info_and_delete_a_room(server, http, admin) -> None:
    spec = {"name": "lounge", "scene": "paper", "config": {"snapshot_rate": 30.0, "max_players": 4}}
    r = http.post("/rooms", json=spec, headers=admin)
    assert r.status_code == 201, r.text
    info = r.json()
    assert info["name"] == "lounge" and info["scene"] == "paper"
    assert info["snapshot_rate"] == 30.0 and info["max_players"] == 4
    assert info["players"] == [] and info["require_token"] is False
    assert {"table", "cube"} <= set(info["props"])
    assert "lounge" in [room["name"] for room in http.get("/rooms").json()]
    assert server.server.hubs["lounge"].room.running

    got = http.get("/rooms/lounge").json()
    assert got["name"] == "lounge" and got["running"] is True
    assert got["tick"] >= info["tick"]

    assert http.post("/rooms", json=spec, headers=admin).status_code == 409  # exists already
    assert http.get("/healthz").json()["rooms"] == len(server.server.hubs)

    room = server.server.hubs["lounge"].room
    assert http.delete("/rooms/lounge", headers=admin).status_code == 204
    assert not room.running
    assert http.get("/rooms/lounge").status_code == 404
    assert "lounge" not in [room["name"] for room in http.get("/rooms").json()]
    assert http.delete("/rooms/lounge", headers=admin).status_code == 404


def test_bad_room_specifications_are_refused(http, admin) -> None:
    cases = [
        ({"name": "x", "scene": "no-such-scene"}, 400),
        ({"name": "x", "config": {"timestep": 1.0}}, 400),
        ({"name": "x", "config": {"warp_drive": True}}, 400),
        ({"name": "x", "scene": {"props": "many"}}, 400),
        ({"name": "x", "scene": {"props": [{"shape": "box"}]}}, 400),
        ({"name": "not a name!"}, 422),
        ({"name": ""}, 422),
        ({}, 422),
    ]
    for spec, status in cases:
        r = http.post("/rooms", json=spec, headers=admin)
        assert r.status_code == status, (spec, r.status_code, r.text)
        assert r.json()["detail"]
    assert "x" not in [room["name"] for room in http.get("/rooms").json()]


def test_the_admin_api_needs_the_admin_key(server, http, admin, new_room) -> None:
    new_room("keyed")
    wrong = {"X-Admin-Key": "certainly-not-it"}
    for headers in ({}, wrong):
        assert http.post("/rooms", json={"name": "nokey"}, headers=headers).status_code == 401
        assert http.delete("/rooms/keyed", headers=headers).status_code == 401
        r = http.post("/rooms/keyed/tokens", json={"player_name": "ada"}, headers=headers)
        assert r.status_code == 401
        assert "X-Admin-Key" in r.json()["detail"]
    assert "keyed" in server.server.hubs  # nothing happened
    assert "nokey" not in server.server.hubs
    # reading needs no key
    assert http.get("/rooms/keyed").status_code == 200
    assert http.get("/rooms/keyed/geometry").status_code == 200


def test_tokens_for_unknown_rooms_and_bad_names(http, admin, new_room) -> None:
    new_room("tok")
    assert (
        http.post("/rooms/none/tokens", json={"player_name": "a"}, headers=admin).status_code == 404
    )
    assert (
        http.post("/rooms/tok/tokens", json={"player_name": ""}, headers=admin).status_code == 422
    )
    assert (
        http.post("/rooms/tok/tokens", json={"player_name": "x" * 33}, headers=admin).status_code
        == 422
    )
    r = http.post("/rooms/tok/tokens", json={"player_name": "ada"}, headers=admin)
    assert r.status_code == 201 and len(r.json()["token"]) >= 24


def test_geometry_lists_the_floor_props_and_avatars(server, http, new_room, hello, wire) -> None:
    new_room("geo", scene="paper")

    async def scenario() -> int:
        peer = await wire.Peer.open(server.ws_url("geo"))
        w = await peer.join(hello("ada"))
        return w.player_id

    pid = wire.run(scenario())  # the peer dropped: its avatar waits for resume_s
    g = http.get("/rooms/geo/geometry").json()
    assert g["floor"]["size"] == [10.0, 10.0]
    assert {"cube", "bottle"} <= set(g["props"])
    avatar = g["avatars"][str(pid)]
    assert avatar["name"] == "ada" and avatar["bodies"][0]["geoms"]
    assert http.get("/rooms/nope/geometry").status_code == 404


def test_openapi_and_docs(http) -> None:
    spec = http.get("/openapi.json")
    assert spec.status_code == 200
    paths = spec.json()["paths"]
    for path in ("/rooms", "/rooms/{name}", "/rooms/{name}/geometry", "/rooms/{name}/tokens"):
        assert path in paths
    assert {"get", "post"} <= set(paths["/rooms"])
    assert "delete" in paths["/rooms/{name}"]
    assert "/healthz" in paths and "/metrics" in paths
    docs = http.get("/docs")
    assert docs.status_code == 200 and "swagger" in docs.text.lower()


def test_an_open_server_without_an_admin_key_and_its_start_up_rooms() -> None:
    cfg = ServerConfig.load(environ={}, rooms=(("demo", "empty"), ("hall", "paper")))
    assert cfg.admin_key is None
    with BackgroundServer(cfg) as bg, httpx.Client(base_url=bg.url) as http:
        assert sorted(r["name"] for r in http.get("/rooms").json()) == ["demo", "hall"]
        assert http.post("/rooms", json={"name": "more"}).status_code == 201  # no key needed
        assert http.get("/healthz").json() == {"status": "ok", "rooms": 3}
        rooms = [h.room for h in bg.server.hubs.values()]
    assert not any(room.running for room in rooms)  # shut down with the server


def test_healthz_names_a_room_whose_physics_thread_died(http, new_room, wire) -> None:
    room = new_room("sick")
    wire.break_physics(room)
    r = http.get("/healthz")
    assert r.status_code == 503
    assert "sick" in r.json()["detail"] and "the simulation broke" in r.json()["detail"]
    assert room.error is not None


def test_sigterm_says_bye_to_every_client_and_exits_within_the_grace_period(
    tmp_path, hello, wire
) -> None:
    grace = 5.0
    config = tmp_path / "server.json"
    config.write_text(json.dumps({"rooms": {"lobby": "empty"}, "shutdown_grace_s": grace}))
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    cmd = [sys.executable, "-m", "pliant.cli.main", "server", "--port", str(port)]
    proc = subprocess.Popen([*cmd, "--config", str(config), "--log-level", "warning"])
    url = f"http://127.0.0.1:{port}"
    try:

        async def scenario() -> tuple[list[Bye], float]:
            async def up() -> bool:
                try:
                    async with httpx.AsyncClient(timeout=2.0) as client:
                        return (await client.get(url + "/healthz")).status_code == 200
                except httpx.HTTPError:
                    return False

            await wire.until(up, timeout=60.0, what="the server to start")
            peers = [await wire.Peer.open(f"ws://127.0.0.1:{port}/ws/lobby") for _ in range(2)]
            await peers[0].join(hello("ada"), timeout=30.0)
            await peers[1].join(hello("watcher", mode="spectator"), timeout=30.0)
            proc.send_signal(signal.SIGTERM)
            t0 = time.monotonic()
            byes = [await p.next(Bye, timeout=grace) for p in peers]
            await asyncio.to_thread(proc.wait, grace + 5.0)
            return byes, time.monotonic() - t0

        byes, took = wire.run(scenario(), timeout=120.0)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert [b.reason for b in byes] == ["the server is shutting down"] * 2
    # after its shutdown uvicorn re-raises the signal it caught, as a process should
    assert proc.returncode in (0, -signal.SIGTERM)
    assert took < grace + 3.0  # the grace, and the rooms' threads stopping
