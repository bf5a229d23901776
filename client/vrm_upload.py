"""Bring a VRM avatar along: read it, and hand the file to the server once.

`vrm_avatar(path, server, mass)` reads the file (VrmError if it is unusable), builds
its description (colliders fitted to its skin), and PUTs the file to the server's
/vrm unless a HEAD says the server has it already (it is kept by its SHA-256). The
server's URL is the WebSocket one (ws://host:port), turned into http. A server with an
admin key wants a credential for the PUT (server/vrm_routes.py): `UploadAuth` carries the
admin key, or the room, player name and join token the player joins with.
"""

from __future__ import annotations

import json
import urllib.error
import urllib.parse
import urllib.request
from dataclasses import dataclass
from pathlib import Path

from pliant.shared.avatar import AvatarDescription
from pliant.shared.errors import ConfigError
from pliant.shared.vrm import read_vrm_bytes, vrm_description
from pliant.shared.vrm.gltf import read_file

TIMEOUT_S = 30.0


def http_base(server: str) -> str:
    """http(s)://host:port of a ws(s)://host:port server address."""
    base = server.rstrip("/")
    for ws, http in (("wss://", "https://"), ("ws://", "http://")):
        if base.startswith(ws):
            return http + base[len(ws) :]
    if base.startswith(("http://", "https://")):
        return base
    raise ConfigError(f"server {server!r}: expected ws://HOST:PORT")


@dataclass(frozen=True)
class UploadAuth:
    """What a PUT /vrm shows: the admin key, or a join token for `player_name` in `room`."""

    admin_key: str | None = None
    room: str | None = None
    player_name: str | None = None
    token: str | None = None

    def headers(self) -> dict[str, str]:
        out = {"X-Admin-Key": self.admin_key} if self.admin_key else {}
        if self.token:
            out["X-Join-Token"] = self.token
        return out

    def query(self) -> str:
        pairs = [("room", self.room), ("player_name", self.player_name)] if self.token else []
        return "".join(f"&{k}={urllib.parse.quote(v)}" for k, v in pairs if v)


def upload(base: str, data: bytes, name: str, sha: str, auth: UploadAuth | None = None) -> bool:
    """PUT the file unless the server has it; True if it was sent."""
    auth = auth or UploadAuth()
    url = f"{base}/vrm/{sha}"
    try:
        urllib.request.urlopen(urllib.request.Request(url, method="HEAD"), timeout=TIMEOUT_S)
        return False
    except urllib.error.HTTPError as e:
        if e.code != 404:
            raise ConfigError(f"{url}: HTTP {e.code}") from None
    except urllib.error.URLError as e:
        raise ConfigError(f"{url}: {e.reason}") from None
    req = urllib.request.Request(
        f"{base}/vrm?name={urllib.parse.quote(name)}{auth.query()}",
        data=data,
        method="PUT",
        headers={"Content-Type": "model/gltf-binary", **auth.headers()},
    )
    try:
        with urllib.request.urlopen(req, timeout=TIMEOUT_S) as resp:
            got = json.loads(resp.read())["sha256"]
    except urllib.error.HTTPError as e:
        detail = e.read().decode(errors="replace")[:500]
        raise ConfigError(f"the server refused {name}: HTTP {e.code} {detail}") from None
    except urllib.error.URLError as e:
        raise ConfigError(f"{base}/vrm: {e.reason}") from None
    if got != sha:
        raise ConfigError(f"the server kept {name} as {got}, not {sha}")
    return True


def vrm_avatar(
    path: str | Path,
    server: str | None,
    mass: float | str | None = None,
    auth: UploadAuth | None = None,
) -> AvatarDescription:
    """The description of a VRM file; the file uploaded to `server` if given and needed."""
    data, name = read_file(str(path))
    vrm = read_vrm_bytes(data, name)
    desc = vrm_description(vrm, mass)
    if server is not None:
        upload(http_base(server), data, name, vrm.sha256, auth)
    return desc
