"""REST routes of rooms and their join tokens:

GET    /rooms                          every room's info
POST   /rooms                          create one (admin key)
GET    /rooms/{name}                   its info (players, real-time factor, ...)
DELETE /rooms/{name}                   close it, Bye to its clients (admin key)
GET    /rooms/{name}/geometry          the bodies of its avatars and props, in order
POST   /rooms/{name}/tokens            issue a join token (admin key)
DELETE /rooms/{name}/tokens/{token}    revoke one: its holder gets Bye (admin key)
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from fastapi import APIRouter, Header, HTTPException, Response
from pydantic import BaseModel, Field

from pliant.server.auth import MAX_TOKEN_TTL_S, admin_ok
from pliant.server.hub import Hub
from pliant.server.service import RoomSpec, Server

#: raises HTTP 401 unless it is given the admin key (the X-Admin-Key header's value)
AdminCheck = Callable[[str | None], None]


class TokenRequest(BaseModel):
    player_name: str = Field(min_length=1, max_length=32)
    ttl_s: float | None = Field(
        default=None,
        gt=0.0,
        le=MAX_TOKEN_TTL_S,
        description="seconds the token is good for; omitted: until revoked",
    )


def admin_check(admin_key: str | None) -> AdminCheck:
    """The check of the X-Admin-Key header against the server's `admin_key`."""

    def need_admin(key: str | None) -> None:
        if not admin_ok(admin_key, key):
            raise HTTPException(401, "this needs the admin key (header X-Admin-Key)")

    return need_admin


def hub_of(server: Server, name: str) -> Hub:
    """The room's hub, or HTTP 404."""
    hub = server.hubs.get(name)
    if hub is None:
        raise HTTPException(404, f"no room {name!r}")
    return hub


def rooms_router(server: Server, need_admin: AdminCheck) -> APIRouter:
    router = APIRouter()

    @router.get("/rooms")
    async def list_rooms() -> list[dict[str, Any]]:
        return [h.room.info() for h in server.hubs.values()]

    @router.post("/rooms", status_code=201)
    async def create_room(
        spec: RoomSpec, x_admin_key: str | None = Header(default=None)
    ) -> dict[str, Any]:
        need_admin(x_admin_key)
        hub = await server.create_room(spec)
        return hub.room.info()

    @router.get("/rooms/{name}")
    async def room_info(name: str) -> dict[str, Any]:
        return hub_of(server, name).room.info()

    @router.delete("/rooms/{name}", status_code=204)
    async def delete_room(name: str, x_admin_key: str | None = Header(default=None)) -> Response:
        need_admin(x_admin_key)
        hub_of(server, name)
        await server.delete_room(name)
        return Response(status_code=204)

    @router.get("/rooms/{name}/geometry")
    async def geometry(name: str) -> dict[str, Any]:
        return hub_of(server, name).room.geometry()

    @router.post("/rooms/{name}/tokens", status_code=201)
    async def issue_token(
        name: str, body: TokenRequest, x_admin_key: str | None = Header(default=None)
    ) -> dict[str, Any]:
        need_admin(x_admin_key)
        return {
            "token": hub_of(server, name).room.tokens.issue(body.player_name, body.ttl_s),
            "player_name": body.player_name,
            "ttl_s": body.ttl_s,
        }

    @router.delete("/rooms/{name}/tokens/{token}", status_code=204)
    async def revoke_token(
        name: str, token: str, x_admin_key: str | None = Header(default=None)
    ) -> Response:
        need_admin(x_admin_key)
        hub = hub_of(server, name)
        if not hub.room.tokens.revoke(token):
            raise HTTPException(404, f"room {name!r} has no such token (or it expired)")
        await server.revoked(hub, token)
        return Response(status_code=204)

    return router
