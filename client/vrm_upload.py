"""Bring a VRM avatar along: read it, and hand the file to the server once.

`vrm_avatar(path, server, mass)` reads the file (VrmError if it is unusable), builds
its description (colliders fitted to its skin), and PUTs the file to the server's
/vrm unless a HEAD says the server has it already (it is kept by its SHA-256). The
server's URL is the WebSocket one (ws://host:port), turned into http. A server with an
admin key wants a credential for the PUT (server/vrm_routes.py): `UploadAuth` carries the
admin key, or the room, player name and join token the player joins with.
"""

from __future__ import annotations

import http.client
import json
import select
import socket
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
#: How long a PUT waits for the server's "100 Continue" before it sends the body anyway
#: (RFC 9110 15.2.1: a server or proxy may not answer the expectation) [s]
CONTINUE_WAIT_S = 3.0


def http_base(server: str) -> str:
    """http(s)://host:port of a ws(s)://host:port server address."""
    base = server.rstrip("/")
    for ws, scheme in (("wss://", "https://"), ("ws://", "http://")):
        if base.startswith(ws):
            return scheme + base[len(ws) :]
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
    url = f"{base}/vrm?name={urllib.parse.quote(name)}{auth.query()}"
    headers = {"Content-Type": "model/gltf-binary", **auth.headers()}
    try:
        status, body = _put(url, data, headers)
    except OSError as e:
        raise ConfigError(f"{base}/vrm: {e}") from None
    if status >= 300:
        detail = body.decode(errors="replace")[:500]
        raise ConfigError(f"the server refused {name}: HTTP {status} {detail}")
    try:
        got = json.loads(body)["sha256"]
    except (ValueError, KeyError, TypeError):
        raise ConfigError(
            f"{base}/vrm answered {status} without a sha256: {body[:200]!r}"
        ) from None
    if got != sha:
        raise ConfigError(f"the server kept {name} as {got}, not {sha}")
    return True


def _put(url: str, data: bytes, headers: dict[str, str]) -> tuple[int, bytes]:
    """PUT data with `Expect: 100-continue` -> (status, body).

    A server that refuses the upload (no credential, too large, rate-limited) answers
    before it reads the body and closes; a client that had started sending the body
    then meets a broken pipe instead of the answer. With the expectation the body goes
    out only after "100 Continue" (or after CONTINUE_WAIT_S without an answer), and a
    refusal is read whole."""
    parts = urllib.parse.urlsplit(url)
    kind = http.client.HTTPSConnection if parts.scheme == "https" else http.client.HTTPConnection
    conn = kind(parts.hostname or "127.0.0.1", parts.port, timeout=TIMEOUT_S)
    try:
        conn.putrequest("PUT", f"{parts.path}?{parts.query}" if parts.query else parts.path)
        for k, v in {**headers, "Content-Length": str(len(data)), "Expect": "100-continue"}.items():
            conn.putheader(k, v)
        conn.endheaders()
        sock = conn.sock
        assert sock is not None  # endheaders connected it
        answered, _, _ = select.select([sock], [], [], CONTINUE_WAIT_S)
        if answered:
            head = sock.recv(4096, socket.MSG_PEEK)
            if head.split(b" ", 2)[1:2] == [b"100"]:  # "HTTP/1.1 100 Continue" and its headers
                end = head.find(b"\r\n\r\n")
                if end < 0:
                    raise ConfigError(f"{url}: a 100 Continue longer than 4 kB")
                sock.recv(end + 4)  # nothing follows it until the body is sent
            else:  # the final answer, before the body: a refusal
                early = http.client.HTTPResponse(sock, method="PUT")
                early.begin()
                return early.status, early.read()
        sock.sendall(data)
        resp = conn.getresponse()
        return resp.status, resp.read()
    finally:
        conn.close()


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
