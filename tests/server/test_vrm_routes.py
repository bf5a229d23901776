"""Who may PUT /vrm, how often, and how much the server keeps: a real server over real
HTTP (and a real WebSocket join for a file a player wears)."""

from __future__ import annotations

import time
from collections.abc import Iterator

import httpx
import pytest

from pliant.bench.avatars import GODETTE, ROBOT
from pliant.client.vrm_upload import UploadAuth, upload, vrm_avatar
from pliant.server.app import BackgroundServer
from pliant.server.config import ServerConfig
from pliant.server.vrm_routes import UPLOAD_BURST
from pliant.shared.errors import ConfigError

KEY = "vrm-admin-key-for-tests"


class Clock:
    """The server's clock: monotonic time plus a shift the test moves on."""

    def __init__(self) -> None:
        self.shift = 0.0

    def __call__(self) -> float:
        return time.monotonic() + self.shift


@pytest.fixture(scope="module")
def clock() -> Clock:
    return Clock()


@pytest.fixture(scope="module")
def keyed(clock: Clock) -> Iterator[BackgroundServer]:
    cfg = ServerConfig.load(environ={"PLIANT_ADMIN_KEY": KEY}, rooms=())
    with BackgroundServer(cfg, clock=clock) as bg:
        with httpx.Client(base_url=bg.url, timeout=30.0) as c:
            for name, token in (("locked", True), ("open", False)):
                r = c.post(
                    "/rooms",
                    json={"name": name, "scene": "empty", "config": {"require_token": token}},
                    headers={"X-Admin-Key": KEY},
                )
                assert r.status_code == 201, r.text
        yield bg


@pytest.fixture
def http(keyed: BackgroundServer, clock: Clock) -> Iterator[httpx.Client]:
    clock.shift += 3600.0  # every test starts with full buckets
    with httpx.Client(base_url=keyed.url, timeout=30.0) as c:
        yield c


def token_for(http: httpx.Client, room: str, name: str) -> str:
    r = http.post(f"/rooms/{room}/tokens", json={"player_name": name}, headers={"X-Admin-Key": KEY})
    assert r.status_code == 201, r.text
    return str(r.json()["token"])


def test_an_upload_without_a_credential_is_refused_saying_what_is_wanted(
    http: httpx.Client, keyed: BackgroundServer
) -> None:
    r = http.put("/vrm", content=ROBOT.read_bytes())
    assert r.status_code == 401
    assert "X-Admin-Key" in r.json()["detail"] and "X-Join-Token" in r.json()["detail"]
    wrong = http.put("/vrm", content=ROBOT.read_bytes(), headers={"X-Admin-Key": "not-the-key"})
    assert wrong.status_code == 401 and "admin key" in wrong.json()["detail"]
    assert len(keyed.server.vrms) == 0  # nothing was kept


def test_the_admin_key_uploads(http: httpx.Client, keyed: BackgroundServer) -> None:
    r = http.put("/vrm", content=ROBOT.read_bytes(), headers={"X-Admin-Key": KEY})
    assert r.status_code in (200, 201), r.text
    assert r.json()["sha256"] in keyed.server.vrms


def test_a_join_token_uploads_for_its_player_and_room_only(http: httpx.Client) -> None:
    token = token_for(http, "locked", "ada")
    data = ROBOT.read_bytes()

    def put(room: str, name: str, tok: str) -> httpx.Response:
        return http.put(
            "/vrm",
            content=data,
            params={"room": room, "player_name": name},
            headers={"X-Join-Token": tok},
        )

    assert put("locked", "ada", token).status_code in (200, 201)
    other = put("locked", "bob", token)
    assert other.status_code == 401 and "'bob'" in other.json()["detail"]
    assert put("locked", "ada", "made-up").status_code == 401
    nowhere = put("nowhere", "ada", token)
    assert nowhere.status_code == 401 and "no room 'nowhere'" in nowhere.json()["detail"]
    r = http.delete(f"/rooms/locked/tokens/{token}", headers={"X-Admin-Key": KEY})
    assert r.status_code == 204
    revoked = put("locked", "ada", token)
    assert revoked.status_code == 401 and "revoked" in revoked.json()["detail"]


def test_uploads_are_rate_limited_per_address(http: httpx.Client, clock: Clock) -> None:
    data = ROBOT.read_bytes()
    codes = [http.put("/vrm", content=data).status_code for _ in range(int(UPLOAD_BURST) + 1)]
    assert codes[:-1] == [401] * int(UPLOAD_BURST)  # counted although refused: no guessing
    assert codes[-1] == 429
    r = http.put("/vrm", content=data)
    assert r.status_code == 429 and "too many VRM uploads from 127.0.0.1" in r.json()["detail"]
    assert int(r.headers["Retry-After"]) >= 1
    # the admin is not limited; the others again after a minute
    assert http.put("/vrm", content=data, headers={"X-Admin-Key": KEY}).status_code == 200
    clock.shift += 60.0
    assert http.put("/vrm", content=data).status_code == 401


def test_the_client_uploads_with_its_join_token(
    http: httpx.Client, keyed: BackgroundServer
) -> None:
    token = token_for(http, "locked", "cy")
    ws = keyed.url.replace("http", "ws", 1)
    data = GODETTE.read_bytes()
    import hashlib

    sha = hashlib.sha256(data).hexdigest()
    with pytest.raises(ConfigError, match="HTTP 401"):
        upload(keyed.url, data, "g.vrm", sha)
    desc = vrm_avatar(GODETTE, ws, auth=UploadAuth(room="locked", player_name="cy", token=token))
    assert desc.vrm == sha and sha in keyed.server.vrms


def test_a_refused_upload_is_told_why_however_large_the_file(keyed: BackgroundServer) -> None:
    """The server refuses before it reads the body; the client sends the body only after
    "100 Continue", so it reads the refusal instead of meeting a broken pipe."""
    import hashlib

    data = bytes(24 << 20)  # far more than the sockets buffer: the old client hit EPIPE
    with pytest.raises(ConfigError, match="HTTP 401"):
        upload(keyed.url, data, "big.vrm", hashlib.sha256(data).hexdigest())
