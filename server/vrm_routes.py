"""The HTTP routes of VRM files (the store is vrm_store.py):

    PUT  /vrm            the file's bytes as the body -> 201 {"sha256", "bytes"} (200 if known)
    GET  /vrm/{sha256}   the file (model/gltf-binary); HEAD says whether it is here
    GET  /rooms/{name}/vrm   {player id: sha256} of the players whose avatar has a VRM

Who may PUT (the server's own key and token scheme, docs/protocol.md):
- with the admin key (header `X-Admin-Key`), without a rate limit;
- with a join token of a room (header `X-Join-Token`, and `room` and `player_name` in the
  query): the token must admit that player name to that room now, as a Hello's would;
- anyone, when the server has no admin key (an open server: its admin API is open too).
Everything but the admin key is rate limited per address (a token bucket of
`uploads_per_min`, burst `upload_burst`), checked before the token, so that guessing
tokens is as slow as uploading. Refusals: 401 (no or a wrong credential, saying which is
wanted), 429 with Retry-After, 413 (over the size limit, as soon as the body passes it),
400 (the VRM reader's message), 507 (the store is full of files players wear).
"""

from __future__ import annotations

import asyncio
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

from fastapi import APIRouter, Header, HTTPException, Request, Response

from pliant.server.auth import Tokens, admin_ok
from pliant.server.vrm_store import StoreFull, VrmStore
from pliant.shared.protocol.limits import TokenBucket
from pliant.shared.vrm import VrmError

MEDIA_TYPE = "model/gltf-binary"
UPLOADS_PER_MIN = 6.0
UPLOAD_BURST = 6.0
#: Addresses remembered at most; beyond it, the ones with full buckets are forgotten.
MAX_ADDRESSES = 4096


@dataclass(frozen=True)
class RoomView:
    """What the routes need of a room: its players by id, and its join tokens if the room
    requires them (None: an open room)."""

    players: Mapping[int, Any]
    tokens: Tokens | None


class UploadGate:
    """Who may upload now: the credential rules above and the per-address buckets (the
    asyncio side only: not thread-safe). Time is passed in [s]."""

    def __init__(
        self,
        admin_key: str | None,
        rooms: Callable[[str], RoomView | None],
        uploads_per_min: float = UPLOADS_PER_MIN,
        burst: float = UPLOAD_BURST,
    ) -> None:
        self.admin_key = admin_key
        self.rooms = rooms
        self.per_s = uploads_per_min / 60.0
        self.burst = burst
        self._buckets: dict[str, TokenBucket] = {}

    def check(
        self,
        address: str,
        now: float,
        admin_key: str | None,
        room: str | None,
        player_name: str | None,
        token: str | None,
    ) -> None:
        """HTTPException(401 or 429) unless this upload may go on."""
        if self.admin_key is not None and admin_key is not None:
            if admin_ok(self.admin_key, admin_key):
                return
            raise HTTPException(401, "the admin key (header X-Admin-Key) is wrong")
        self._take(address, now)
        if token is None and self.admin_key is None:
            return  # an open server
        if token is None or not room or not player_name:
            raise HTTPException(
                401,
                "uploading a VRM needs the admin key (header X-Admin-Key) or a join token "
                "(header X-Join-Token, with ?room=ROOM&player_name=NAME it was issued for)",
            )
        found = self.rooms(room)
        if found is None:
            raise HTTPException(401, f"no room {room!r} to check the join token against")
        if found.tokens is None:
            if self.admin_key is None:
                return
            raise HTTPException(
                401, f"room {room!r} issues no join tokens: upload with the admin key"
            )
        if not found.tokens.check(token, player_name):
            raise HTTPException(
                401,
                f"the join token is not good for player {player_name!r} in room {room!r} "
                "(unknown, expired or revoked)",
            )

    def _take(self, address: str, now: float) -> None:
        bucket = self._buckets.get(address)
        if bucket is None:
            if len(self._buckets) >= MAX_ADDRESSES:
                for a in [a for a, b in self._buckets.items() if _full(b, now)]:
                    del self._buckets[a]
            bucket = self._buckets[address] = TokenBucket(self.per_s, self.burst, now)
        if not bucket.allow(1.0, now):
            wait = max(1, math.ceil((1.0 - bucket.tokens) / self.per_s))
            raise HTTPException(
                429,
                f"too many VRM uploads from {address}: at most {self.per_s * 60:g} a minute "
                f"(burst {self.burst:g}); try again in {wait} s",
                headers={"Retry-After": str(wait)},
            )


def _full(bucket: TokenBucket, now: float) -> bool:
    bucket.refill(now)
    return bucket.tokens >= bucket.burst


async def _body(request: Request, limit: int, name: str) -> bytes:
    """The upload's bytes; 413 naming the file `name` as soon as they pass `limit`."""
    declared = request.headers.get("content-length")
    if declared is not None and declared.isdigit() and int(declared) > limit:
        raise HTTPException(
            413, f"{name}: the file has {declared} bytes; at most {limit} are accepted"
        )
    chunks: list[bytes] = []
    size = 0
    async for chunk in request.stream():
        size += len(chunk)
        if size > limit:
            raise HTTPException(
                413, f"{name}: the file has more than {limit} bytes; that many are accepted"
            )
        chunks.append(chunk)
    return b"".join(chunks)


def room_view(hubs: Mapping[str, Any], name: str) -> RoomView | None:
    """A room of the server's hubs (app.Hub: `.room` a server.room.Room) as the routes
    see it; None if there is none of that name."""
    hub = hubs.get(name)
    if hub is None:
        return None
    room = hub.room
    return RoomView(room.players, room.tokens if room.config.require_token else None)


def worn_vrms(hubs: Mapping[str, Any]) -> frozenset[str]:
    """The VRM hashes the players of every room wear now (the store keeps those)."""
    return frozenset(
        sha
        for hub in list(hubs.values())
        for p in list(hub.room.players.values())
        if (sha := p.avatar.description.vrm) is not None
    )


def vrm_router(
    store: VrmStore,
    hubs: Mapping[str, Any],
    admin_key: str | None,
    clock: Callable[[], float],
    gate: UploadGate | None = None,
) -> APIRouter:
    """The routes above, for the rooms `hubs` (app.Server.hubs); `gate` defaults to the
    rules above with the server's `admin_key`."""
    gate = gate or UploadGate(admin_key, lambda name: room_view(hubs, name))
    router = APIRouter()

    @router.put("/vrm")
    async def upload(
        request: Request,
        name: str = "upload.vrm",
        room: str | None = None,
        player_name: str | None = None,
        x_admin_key: str | None = Header(default=None),
        x_join_token: str | None = Header(default=None),
    ) -> Response:
        address = request.client.host if request.client else "unknown"
        gate.check(address, clock(), x_admin_key, room, player_name, x_join_token)
        data = await _body(request, store.max_bytes, name[:64])
        try:
            sha, new = await asyncio.to_thread(store.put, data, name[:64])
        except VrmError as e:
            raise HTTPException(400, str(e)) from None
        except StoreFull as e:
            raise HTTPException(507, str(e)) from None
        body = f'{{"sha256": "{sha}", "bytes": {len(data)}}}'
        return Response(body, 201 if new else 200, media_type="application/json")

    # HEAD (does the server have it?) shares GET's handler; one operation in the schema
    @router.head("/vrm/{sha}", include_in_schema=False)
    @router.get("/vrm/{sha}")
    async def download(sha: str) -> Response:
        data = store.get(sha)
        if data is None:
            raise HTTPException(404, f"no VRM file {sha[:64]!r} here: PUT it to /vrm first")
        headers = {"Cache-Control": "public, max-age=31536000, immutable", "ETag": f'"{sha}"'}
        return Response(data, media_type=MEDIA_TYPE, headers=headers)

    @router.get("/rooms/{name}/vrm")
    async def room_vrms(name: str) -> dict[str, str]:
        found = gate.rooms(name)
        if found is None:
            raise HTTPException(404, f"no room {name!r}")
        out: dict[str, str] = {}
        for pid, p in list(found.players.items()):
            sha = p.avatar.description.vrm
            if sha is not None and sha in store:
                out[str(pid)] = sha
        return out

    return router
