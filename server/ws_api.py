"""The WebSocket route /ws/{room}: the connection gate before the upgrade, then one
Session per connection (binary frames of docs/protocol.md)."""

from __future__ import annotations

import logging

from fastapi import APIRouter, WebSocket, WebSocketDisconnect
from starlette.types import ASGIApp, Receive, Scope, Send

from pliant.server.service import Server
from pliant.server.session import TRANSPORT_KEY, Session

log = logging.getLogger("pliant.server")


class TransportOf:
    """ASGI middleware: puts the server's transport of each WebSocket connection into its
    scope (`TRANSPORT_KEY`), so that a session can stop reading a connection it cut off
    (Session._hang_up). uvicorn's `send` is a method of its protocol object, which holds
    the transport; anything else leaves the key None."""

    def __init__(self, app: ASGIApp) -> None:
        self.app = app

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] == "websocket":
            protocol = getattr(send, "__self__", None)
            scope[TRANSPORT_KEY] = getattr(protocol, "transport", None)
        await self.app(scope, receive, send)


def ws_router(server: Server) -> APIRouter:
    router = APIRouter()

    @router.websocket("/ws/{name}")
    async def ws(websocket: WebSocket, name: str) -> None:
        address = websocket.client.host if websocket.client else "unknown"
        now = server.clock()
        why = server.gate.admit(address, now)
        if why is not None:  # refused before the upgrade: an HTTP 403, nothing more
            if server.gate.worth_logging(address, now):
                log.warning("refused WebSocket connections: %s (logged once a minute)", why)
            await websocket.close(code=1013, reason=why[:120])
            return
        try:
            await websocket.accept()
        except Exception:
            server.gate.answered()
            raise
        hub = server.hubs.get(name)
        session = Session(
            websocket,
            hub,
            server.avatars,
            server.clock,
            server.limits,
            answered=server.gate.answered,
            stalled=server.loop_stalled,
        )
        session.address = address
        if hub is not None:
            hub.sessions.add(session)
        try:
            await session.serve()
        except WebSocketDisconnect:
            pass
        finally:
            if hub is not None:
                hub.sessions.discard(session)
            await session.finish()

    return router
