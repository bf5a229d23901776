"""VRM files on the server: uploaded once, served by their hash, refused when too big or
broken; a player joining with a VRM avatar is listed with it. Real server, real HTTP
and WebSocket."""

from __future__ import annotations

import hashlib
import socket
from collections.abc import Callable
from types import ModuleType
from urllib.parse import urlsplit

import httpx
import pytest

from pliant.bench.avatars import GODETTE, ROBOT
from pliant.client.vrm_upload import UploadAuth, http_base, upload, vrm_avatar
from pliant.server.app import BackgroundServer
from pliant.server.config import ServerConfig
from pliant.server.vrm_store import StoreFull, VrmStore
from pliant.shared.avatar import build_avatar
from pliant.shared.errors import ConfigError
from pliant.shared.protocol import MAX_MESSAGE_BYTES, Hello, Welcome, encode
from pliant.shared.vrm import MAX_VRM_BYTES

KEYED = UploadAuth(admin_key="admin-key-for-tests")  # the conftest server's key


def test_a_vrm_is_kept_once_and_served_by_its_hash(
    http: httpx.Client, admin: dict[str, str]
) -> None:
    data = ROBOT.read_bytes()
    sha = hashlib.sha256(data).hexdigest()
    assert http.head(f"/vrm/{sha}").status_code in (200, 404)
    first = http.put("/vrm", content=data, params={"name": "debug_robot.vrm"}, headers=admin)
    assert first.status_code in (200, 201), first.text
    assert first.json() == {"sha256": sha, "bytes": len(data)}
    again = http.put("/vrm", content=data, headers=admin)
    assert again.status_code == 200  # known already: nothing new kept
    got = http.get(f"/vrm/{sha}")
    assert got.status_code == 200 and got.content == data
    assert got.headers["content-type"] == "model/gltf-binary"
    assert http.head(f"/vrm/{sha}").status_code == 200
    missing = http.get(f"/vrm/{'0' * 64}")
    assert missing.status_code == 404 and "PUT it to /vrm" in missing.json()["detail"]


def test_a_file_over_the_limit_is_refused_with_413(
    http: httpx.Client, admin: dict[str, str]
) -> None:
    r = http.put(
        "/vrm", content=b"glTF" + bytes(MAX_VRM_BYTES), params={"name": "big.vrm"}, headers=admin
    )
    assert r.status_code == 413
    assert r.json()["detail"].startswith("big.vrm:") and str(MAX_VRM_BYTES) in r.json()["detail"]


def test_a_file_of_a_gigabyte_is_refused_before_its_body_is_sent(
    server: BackgroundServer, admin: dict[str, str]
) -> None:
    """An upload that declares 1 GiB and waits for "100 Continue" (as `pliant client`
    does) is answered 413, naming the file, without a byte of the body sent."""
    url = urlsplit(server.url)
    head = (
        f"PUT /vrm?name=huge.vrm HTTP/1.1\r\nHost: {url.netloc}\r\n"
        f"X-Admin-Key: {admin['X-Admin-Key']}\r\nContent-Length: {2**30}\r\n"
        "Expect: 100-continue\r\nConnection: close\r\n\r\n"
    )
    reply = b""
    with socket.create_connection((url.hostname, url.port), timeout=30.0) as s:
        s.sendall(head.encode())
        while chunk := s.recv(65536):
            reply += chunk
    status, _, body = reply.partition(b"\r\n\r\n")
    assert status.startswith(b"HTTP/1.1 413"), reply[:200]
    assert b'"huge.vrm: the file has 1073741824 bytes' in body, body


@pytest.mark.parametrize(
    ("make", "fragment"),
    [
        (lambda f: GODETTE.read_bytes()[:40_000], "truncated"),
        (lambda f: f.truncated(ROBOT), "truncated"),
        (lambda f: b'{"asset": {"version": "2.0"}}', "not a glTF binary"),
        (lambda f: b"", "not a glTF binary"),
        (lambda f: f.without_vrm(GODETTE), "without a VRM extension"),
        (lambda f: f.without_vrm(ROBOT), "without a VRM extension"),
        (lambda f: f.without_bone(GODETTE, "leftHand"), "lacks required bones: leftHand"),
        (lambda f: f.without_bone(ROBOT, "hips"), "lacks required bones: hips"),
        (lambda f: f.with_vertices(ROBOT, 1_000_000), "1000072 vertices; at most"),
    ],
    ids=[
        "truncated-0.x",
        "truncated-1.0",
        "json",
        "empty",
        "no-vrm-0.x",
        "no-vrm-1.0",
        "no-bone-0.x",
        "no-bone-1.0",
        "million-vertices",
    ],
)
def test_a_broken_file_is_refused_with_400_saying_why(
    http: httpx.Client,
    admin: dict[str, str],
    make: Callable[[ModuleType], bytes],
    fragment: str,
    vrm_files: ModuleType,
) -> None:
    body = make(vrm_files)
    r = http.put("/vrm", content=body, params={"name": "mine.vrm"}, headers=admin)
    assert r.status_code == 400
    detail = r.json()["detail"]
    assert detail.startswith("mine.vrm:") and fragment in detail
    assert http.get("/healthz").status_code == 200  # the server is still well


def test_the_client_uploads_only_when_the_server_lacks_the_file(server: BackgroundServer) -> None:
    data = GODETTE.read_bytes()
    sha = hashlib.sha256(data).hexdigest()
    base = http_base(server.ws_url("x").rsplit("/ws/", 1)[0])
    assert base == server.url
    had = sha in server.server.vrms
    assert upload(base, data, "Godette_vrm_v4.vrm", sha, KEYED) is (not had)
    assert sha in server.server.vrms
    assert upload(base, data, "Godette_vrm_v4.vrm", sha, KEYED) is False  # the second: not


def test_the_client_says_what_the_server_refused(server: BackgroundServer) -> None:
    data = GODETTE.read_bytes()[:50_000]
    with pytest.raises(ConfigError, match=r"refused cut\.vrm: HTTP 400"):
        upload(server.url, data, "cut.vrm", hashlib.sha256(data).hexdigest(), KEYED)


def test_a_player_joins_as_a_vrm_avatar_and_pages_can_find_its_file(
    server: BackgroundServer, new_room, http: httpx.Client, wire
) -> None:
    room = new_room("vrmroom")
    server_ws = server.ws_url("vrmroom").rsplit("/ws/", 1)[0]
    desc = vrm_avatar(GODETTE, server_ws, auth=KEYED)
    model = build_avatar(desc)
    hello = Hello("godette", avatar=desc.to_dict())
    assert len(encode(hello)) < MAX_MESSAGE_BYTES // 16  # fitted colliders and all

    async def scenario() -> Welcome:
        peer = await wire.Peer.open(server.ws_url("vrmroom"))
        await wire.until(lambda: room.tick > 0, what="the room to tick")
        w: Welcome = await peer.join(hello)
        listed = http.get("/rooms/vrmroom/vrm").json()
        assert listed == {str(w.player_id): desc.vrm}
        await peer.leave()
        return w

    w = wire.run(scenario())
    assert w.avatar_hash == model.hash  # the server built the fitted colliders too
    assert "leftHand_geom" in w.avatar_mjcf and 'type="box"' in w.avatar_mjcf
    assert http.get("/rooms/nowhere/vrm").status_code == 404


def test_the_store_drops_the_least_recently_used_unworn_file_to_stay_in_its_budget() -> None:
    robot, godette = ROBOT.read_bytes(), GODETTE.read_bytes()
    worn: set[str] = set()
    store = VrmStore(max_bytes=len(godette), max_total_bytes=len(godette) + len(robot) // 2)
    store.in_use = lambda: worn
    sha_robot, _ = store.put(robot, "robot.vrm")
    sha_godette, new = store.put(godette, "godette.vrm")  # no room for both: robot goes
    assert new and sha_godette in store and sha_robot not in store
    assert store.total_bytes == len(godette) <= store.max_total_bytes
    worn.add(sha_godette)  # a player wears it now: it stays, the newcomer is refused
    with pytest.raises(StoreFull, match=r"robot\.vrm: the server's VRM store is full"):
        store.put(robot, "robot.vrm")
    assert sha_godette in store and store.total_bytes == len(godette)
    worn.clear()
    assert store.put(robot, "robot.vrm") == (sha_robot, True)
    assert sha_godette not in store and store.total_bytes == len(robot)


def test_a_store_full_of_worn_files_refuses_with_507_saying_so(wire) -> None:
    """A fresh open server whose budget holds Godette and not the robot too: while a
    player wears Godette, the robot is refused; once the player left, it is kept."""
    robot, godette = ROBOT.read_bytes(), GODETTE.read_bytes()
    with BackgroundServer(ServerConfig.load(environ={}, rooms=())) as bg:
        bg.server.vrms.max_total_bytes = len(godette) + len(robot) - 1
        with httpx.Client(base_url=bg.url, timeout=30.0) as http:
            assert http.post("/rooms", json={"name": "r", "scene": "empty"}).status_code == 201
            desc = vrm_avatar(GODETTE, bg.url.replace("http", "ws", 1))  # open: no key

            async def wearing() -> httpx.Response:
                peer = await wire.Peer.open(bg.ws_url("r"))
                await peer.join(Hello("godette", avatar=desc.to_dict()))
                refused = http.put("/vrm", content=robot, params={"name": "r.vrm"})
                await peer.leave()
                return refused

            refused = wire.run(wearing())
            assert refused.status_code == 507
            assert "r.vrm: the server's VRM store is full" in refused.json()["detail"]
            assert http.get("/healthz").status_code == 200
            wire.run(wire.until(lambda: not bg.server.hubs["r"].room.players, what="the leave"))
            kept = http.put("/vrm", content=robot, params={"name": "r.vrm"})
            assert kept.status_code == 201, kept.text
            assert desc.vrm not in bg.server.vrms  # the unworn Godette made room
