"""VRM files on the server: uploaded once, served by their hash, refused when too big or
broken; a player joining with a VRM avatar is listed with it. Real server, real HTTP
and WebSocket."""

from __future__ import annotations

import hashlib
from pathlib import Path

import httpx
import pytest

from pliant.client.vrm_upload import http_base, upload, vrm_avatar
from pliant.server.app import BackgroundServer
from pliant.shared.avatar import build_avatar
from pliant.shared.errors import ConfigError
from pliant.shared.protocol import MAX_MESSAGE_BYTES, Hello, Welcome, encode
from pliant.shared.vrm import MAX_VRM_BYTES

AVATARS = Path(__file__).resolve().parents[2] / ".." / "shared" / "avatars"
GODETTE = AVATARS / "godette" / "Godette_vrm_v4.vrm"
ROBOT = AVATARS / "debug_robot" / "debug_robot.vrm"


def test_a_vrm_is_kept_once_and_served_by_its_hash(http: httpx.Client) -> None:
    data = ROBOT.read_bytes()
    sha = hashlib.sha256(data).hexdigest()
    assert http.head(f"/vrm/{sha}").status_code in (200, 404)
    first = http.put("/vrm", content=data, params={"name": "debug_robot.vrm"})
    assert first.status_code in (200, 201), first.text
    assert first.json() == {"sha256": sha, "bytes": len(data)}
    again = http.put("/vrm", content=data)
    assert again.status_code == 200  # known already: nothing new kept
    got = http.get(f"/vrm/{sha}")
    assert got.status_code == 200 and got.content == data
    assert got.headers["content-type"] == "model/gltf-binary"
    assert http.head(f"/vrm/{sha}").status_code == 200
    missing = http.get(f"/vrm/{'0' * 64}")
    assert missing.status_code == 404 and "PUT it to /vrm" in missing.json()["detail"]


def test_a_file_over_the_limit_is_refused_with_413(http: httpx.Client) -> None:
    r = http.put("/vrm", content=b"glTF" + bytes(MAX_VRM_BYTES))
    assert r.status_code == 413
    assert str(MAX_VRM_BYTES) in r.json()["detail"]


@pytest.mark.parametrize(
    ("body", "fragment"),
    [
        (GODETTE.read_bytes()[:40_000], "truncated"),
        (b'{"asset": {"version": "2.0"}}', "not a glTF binary"),
        (b"", "not a glTF binary"),
    ],
)
def test_a_broken_file_is_refused_with_400_saying_why(
    http: httpx.Client, body: bytes, fragment: str
) -> None:
    r = http.put("/vrm", content=body, params={"name": "mine.vrm"})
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
    assert upload(base, data, "Godette_vrm_v4.vrm", sha) is (not had)
    assert sha in server.server.vrms
    assert upload(base, data, "Godette_vrm_v4.vrm", sha) is False  # the second: not


def test_the_client_says_what_the_server_refused(server: BackgroundServer) -> None:
    data = GODETTE.read_bytes()[:50_000]
    with pytest.raises(ConfigError, match=r"refused cut\.vrm: HTTP 400"):
        upload(server.url, data, "cut.vrm", hashlib.sha256(data).hexdigest())


def test_a_player_joins_as_a_vrm_avatar_and_pages_can_find_its_file(
    server: BackgroundServer, new_room, http: httpx.Client, wire
) -> None:
    room = new_room("vrmroom")
    server_ws = server.ws_url("vrmroom").rsplit("/ws/", 1)[0]
    desc = vrm_avatar(GODETTE, server_ws)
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
