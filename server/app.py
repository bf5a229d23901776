"""The HTTP and WebSocket service: FastAPI routes around the rooms.

REST: rooms (create, list, info, delete, geometry, tokens), /healthz,
/metrics (Prometheus), OpenAPI at /docs. WebSocket: /ws/{room}, binary
frames of the protocol in docs/protocol.md. The spectator page is served at /.
"""

from __future__ import annotations

import asyncio
import contextlib
import time
from collections.abc import AsyncIterator, Callable
from dataclasses import dataclass, field
from importlib import resources
from typing import Any

from fastapi import FastAPI, Header, HTTPException, Request, WebSocket, WebSocketDisconnect
from fastapi.responses import HTMLResponse, JSONResponse, PlainTextResponse, Response
from pydantic import BaseModel, Field

from pliant.server.auth import admin_ok
from pliant.server.config import RoomConfig, ServerConfig
from pliant.server.metrics import render
from pliant.server.room import Room
from pliant.server.scene import Scene
from pliant.server.session import AvatarCache, Session
from pliant.server.simulation import Placement
from pliant.shared.errors import ConfigError, PliantError
from pliant.shared.protocol import Snapshot, broadcast


@dataclass
class Hub:
    """A room and the connections watching it."""

    room: Room
    sessions: set[Session] = field(default_factory=set)
    snapshots: asyncio.Queue[Snapshot] = field(default_factory=lambda: asyncio.Queue(maxsize=8))
    task: asyncio.Task[None] | None = None


class RoomSpec(BaseModel):
    name: str = Field(pattern=r"^[A-Za-z0-9_-]{1,32}$")
    scene: str | dict[str, Any] = "paper"
    config: dict[str, Any] = Field(default_factory=dict)
    spawns: list[tuple[float, float, float]] | None = None


class TokenRequest(BaseModel):
    player_name: str = Field(min_length=1, max_length=32)


class Server:
    """The application state: rooms by name, the avatar cache."""

    def __init__(self, config: ServerConfig, clock: Callable[[], float] = time.monotonic):
        self.config = config
        self.clock = clock
        self.hubs: dict[str, Hub] = {}
        self.avatars = AvatarCache()

    async def create_room(self, spec: RoomSpec) -> Hub:
        if spec.name in self.hubs:
            raise ConfigError(f"room {spec.name!r} exists already")
        if len(self.hubs) >= self.config.max_rooms:
            raise ConfigError(f"the server runs {self.config.max_rooms} rooms at most")
        scene = (
            Scene.builtin(spec.scene)
            if isinstance(spec.scene, str)
            else Scene.from_dict(spec.scene)
        )
        cfg = RoomConfig.from_dict({**self.config.room.__dict__, **spec.config})
        spawns = [Placement(*s) for s in spec.spawns] if spec.spawns else None
        room = await asyncio.to_thread(Room, spec.name, scene, cfg, spawns=spawns)
        hub = Hub(room)
        loop = asyncio.get_running_loop()

        def deliver(snap: Snapshot) -> None:
            def put() -> None:
                if hub.snapshots.full():
                    hub.snapshots.get_nowait()  # a stalled loop: drop the oldest
                hub.snapshots.put_nowait(snap)

            loop.call_soon_threadsafe(put)

        room.on_snapshot(deliver)
        hub.task = asyncio.create_task(self._broadcast(hub), name=f"broadcast-{spec.name}")
        room.start()
        self.hubs[spec.name] = hub
        return hub

    async def delete_room(self, name: str) -> None:
        hub = self.hubs.pop(name)
        for s in list(hub.sessions):
            await s.close("room deleted")
        if hub.task is not None:
            hub.task.cancel()
        await asyncio.to_thread(hub.room.stop)

    async def _broadcast(self, hub: Hub) -> None:
        while True:
            snap = await hub.snapshots.get()
            conns = [s.conn for s in hub.sessions if s.ready]
            if conns:
                broadcast(snap, conns)
            for s in list(hub.sessions):
                s.flush_nowait()
            await hub.room.expire()

    async def shutdown(self) -> None:
        for name in list(self.hubs):
            await self.delete_room(name)


def create_app(
    config: ServerConfig | None = None, clock: Callable[[], float] = time.monotonic
) -> FastAPI:
    cfg = config or ServerConfig()
    server = Server(cfg, clock)

    @contextlib.asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        for name, scene in cfg.rooms:
            await server.create_room(RoomSpec(name=name, scene=scene))
        yield
        await server.shutdown()

    app = FastAPI(
        title="Pliant",
        version="0.1.0",
        lifespan=lifespan,
        description="Rooms of physically responsive avatars. WebSocket protocol: docs/protocol.md.",
    )
    app.state.server = server

    def need_admin(key: str | None) -> None:
        if not admin_ok(cfg.admin_key, key):
            raise HTTPException(401, "this needs the admin key (header X-Admin-Key)")

    def hub_of(name: str) -> Hub:
        hub = server.hubs.get(name)
        if hub is None:
            raise HTTPException(404, f"no room {name!r}")
        return hub

    @app.exception_handler(PliantError)
    async def pliant_error(request: Request, exc: PliantError) -> JSONResponse:
        return JSONResponse({"detail": str(exc)}, status_code=400)

    @app.get("/healthz")
    async def healthz() -> dict[str, Any]:
        stalled = [n for n, h in server.hubs.items() if not h.room.running]
        if stalled:
            raise HTTPException(503, f"rooms not running: {stalled}")
        return {"status": "ok", "rooms": len(server.hubs)}

    @app.get("/metrics", response_class=PlainTextResponse)
    async def metrics() -> Response:
        text = render((n, h.room.metrics) for n, h in server.hubs.items())
        return PlainTextResponse(text, media_type="text/plain; version=0.0.4")

    @app.get("/rooms")
    async def list_rooms() -> list[dict[str, Any]]:
        return [h.room.info() for h in server.hubs.values()]

    @app.post("/rooms", status_code=201)
    async def create_room(
        spec: RoomSpec, x_admin_key: str | None = Header(default=None)
    ) -> dict[str, Any]:
        need_admin(x_admin_key)
        hub = await server.create_room(spec)
        return hub.room.info()

    @app.get("/rooms/{name}")
    async def room_info(name: str) -> dict[str, Any]:
        return hub_of(name).room.info()

    @app.delete("/rooms/{name}", status_code=204)
    async def delete_room(name: str, x_admin_key: str | None = Header(default=None)) -> Response:
        need_admin(x_admin_key)
        hub_of(name)
        await server.delete_room(name)
        return Response(status_code=204)

    @app.get("/rooms/{name}/geometry")
    async def geometry(name: str) -> dict[str, Any]:
        return hub_of(name).room.geometry()

    @app.post("/rooms/{name}/tokens", status_code=201)
    async def issue_token(
        name: str, body: TokenRequest, x_admin_key: str | None = Header(default=None)
    ) -> dict[str, str]:
        need_admin(x_admin_key)
        return {
            "token": hub_of(name).room.tokens.issue(body.player_name),
            "player_name": body.player_name,
        }

    @app.websocket("/ws/{name}")
    async def ws(websocket: WebSocket, name: str) -> None:
        await websocket.accept()
        hub = server.hubs.get(name)
        session = Session(websocket, hub, server.avatars, clock)
        if hub is None:
            await session.refuse("unknown_room", f"no room {name!r}; GET /rooms lists them")
            return
        hub.sessions.add(session)
        try:
            await session.serve()
        except WebSocketDisconnect:
            pass
        finally:
            hub.sessions.discard(session)
            await session.finish()

    static = resources.files("pliant.server") / "static"

    @app.get("/", response_class=HTMLResponse)
    async def index() -> Response:
        page = static / "index.html"
        if not page.is_file():
            return HTMLResponse(
                "<h1>Pliant</h1><p>The spectator page is not built: run <code>make web</code>.</p>",
                503,
            )
        return HTMLResponse(page.read_text())

    @app.get("/static/{path}")
    async def asset(path: str) -> Response:
        f = static / path
        if "/" in path or path.startswith(".") or not f.is_file():
            raise HTTPException(404, "no such file")
        kind = {
            "js": "text/javascript",
            "css": "text/css",
            "map": "application/json",
            "html": "text/html",
        }
        return Response(
            f.read_bytes(), media_type=kind.get(path.rsplit(".", 1)[-1], "application/octet-stream")
        )

    return app
