"""The HTTP and WebSocket service: FastAPI routes around the rooms.

REST: rooms (create, list, info, delete, geometry, tokens), /healthz,
/metrics (Prometheus), OpenAPI at /docs. WebSocket: /ws/{room}, binary
frames of the protocol in docs/protocol.md. The spectator page is served at /.
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import logging
import socket
import threading
import time
from collections.abc import AsyncIterator, Callable
from dataclasses import dataclass, field
from importlib import resources
from types import TracebackType
from typing import Any

from fastapi import FastAPI, Header, HTTPException, Request, WebSocket, WebSocketDisconnect
from fastapi.responses import HTMLResponse, JSONResponse, PlainTextResponse, Response
from pydantic import BaseModel, Field

from pliant.server.auth import MAX_TOKEN_TTL_S, admin_ok
from pliant.server.config import RoomConfig, ServerConfig
from pliant.server.gcwatch import GC_PAUSES
from pliant.server.metrics import render
from pliant.server.process_metrics import process_metrics
from pliant.server.recording_api import add_recording_routes
from pliant.server.room import Room
from pliant.server.session import AvatarCache, Session
from pliant.shared.errors import ConfigError, PliantError
from pliant.shared.protocol import MAX_MESSAGE_BYTES, Limits, Snapshot, broadcast
from pliant.shared.room.model import Placement
from pliant.shared.room.scene import Scene

log = logging.getLogger("pliant.server")

#: uvicorn refuses (closes with 1009) WebSocket messages above this; the protocol's own
#: limit, MAX_MESSAGE_BYTES, is answered with Error too_large below it.
WS_MAX_SIZE = 4 * MAX_MESSAGE_BYTES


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
    ttl_s: float | None = Field(
        default=None,
        gt=0.0,
        le=MAX_TOKEN_TTL_S,
        description="seconds the token is good for; omitted: until revoked",
    )


class RoomExists(PliantError):
    """A room of that name runs already (HTTP 409)."""


class Server:
    """The application state: rooms by name, the avatar cache."""

    def __init__(
        self,
        config: ServerConfig,
        clock: Callable[[], float] = time.monotonic,
        limits: Limits | None = None,
    ):
        self.config = config
        self.clock = clock
        self.limits = limits or Limits()
        self.hubs: dict[str, Hub] = {}
        self.avatars = AvatarCache()
        self._creating: set[str] = set()

    async def create_room(self, spec: RoomSpec) -> Hub:
        if spec.name in self.hubs or spec.name in self._creating:
            raise RoomExists(f"room {spec.name!r} exists already")
        if len(self.hubs) + len(self._creating) >= self.config.max_rooms:
            raise ConfigError(f"the server runs {self.config.max_rooms} rooms at most")
        try:
            scene = (
                Scene.builtin(spec.scene)
                if isinstance(spec.scene, str)
                else Scene.from_dict(spec.scene)
            )
            cfg = RoomConfig.from_dict({**dataclasses.asdict(self.config.room), **spec.config})
            spawns = [Placement(*s) for s in spec.spawns] if spec.spawns else None
        except (KeyError, TypeError, ValueError) as e:
            if isinstance(e, PliantError):
                raise
            raise ConfigError(f"bad room specification: {e!r}") from None
        self._creating.add(spec.name)
        try:
            room = await asyncio.to_thread(Room, spec.name, scene, cfg, spawns=spawns)
        finally:
            self._creating.discard(spec.name)
        hub = Hub(room)
        loop = asyncio.get_running_loop()

        def deliver(snap: Snapshot) -> None:
            def put() -> None:
                if hub.snapshots.full():
                    hub.snapshots.get_nowait()  # a stalled loop: drop the oldest
                hub.snapshots.put_nowait(snap)

            with contextlib.suppress(RuntimeError):  # the loop is closing
                loop.call_soon_threadsafe(put)

        room.on_snapshot(deliver)
        hub.task = asyncio.create_task(self._broadcast(hub), name=f"broadcast-{spec.name}")
        room.start()
        self.hubs[spec.name] = hub
        return hub

    async def delete_room(self, name: str) -> None:
        hub = self.hubs.pop(name)
        await asyncio.gather(*(s.close("room deleted") for s in list(hub.sessions)))
        if hub.task is not None:
            hub.task.cancel()
        await asyncio.to_thread(hub.room.stop)

    async def _broadcast(self, hub: Hub) -> None:
        while True:
            snap = await hub.snapshots.get()
            try:
                self._send_snapshot(hub, snap)
                await hub.room.expire()
            except asyncio.CancelledError:
                raise
            except Exception:  # a bug: keep the room's stream going
                log.exception("room %r: broadcasting snapshot %d failed", hub.room.name, snap.tick)

    @staticmethod
    def _send_snapshot(hub: Hub, snap: Snapshot) -> None:
        """One snapshot to every open connection of the room.

        A connection gets snapshots of ticks after its Welcome only (an older one may
        predate its own avatar), and its first one is `full`: all avatars key-coded."""
        fresh: list[Session] = []
        going: list[Session] = []
        for s in hub.sessions:
            if not s.ready or s.welcome_tick is None or snap.tick <= s.welcome_tick:
                continue
            (going if s.snapshots_sent else fresh).append(s)
        if going:
            broadcast(snap, [s.conn for s in going])
        if fresh:
            broadcast(dataclasses.replace(snap, full=True), [s.conn for s in fresh])
        for s in going + fresh:
            s.snapshots_sent += 1
        for s in list(hub.sessions):
            s.flush_nowait()

    async def shutdown(self) -> None:
        for name in list(self.hubs):
            await self.delete_room(name)


def create_app(
    config: ServerConfig | None = None,
    clock: Callable[[], float] = time.monotonic,
    limits: Limits | None = None,
) -> FastAPI:
    """The service. `limits` are the per-connection rate limits (protocol defaults)."""
    cfg = config or ServerConfig()
    server = Server(cfg, clock, limits)

    @contextlib.asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        GC_PAUSES.install()
        for name, scene in cfg.rooms:
            await server.create_room(RoomSpec(name=name, scene=scene))
        yield
        await asyncio.to_thread(recordings.stop_all)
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
        status = 409 if isinstance(exc, RoomExists) else 400
        return JSONResponse({"detail": str(exc)}, status_code=status)

    @app.get("/healthz")
    async def healthz() -> dict[str, Any]:
        stalled = {
            n: repr(h.room.error) if h.room.error else "stopped"
            for n, h in server.hubs.items()
            if not h.room.running
        }
        if stalled:
            raise HTTPException(503, f"rooms not running: {stalled}")
        return {"status": "ok", "rooms": len(server.hubs)}

    @app.get("/metrics", response_class=PlainTextResponse)
    async def metrics() -> Response:
        text = render(((n, h.room.metrics) for n, h in server.hubs.items()), GC_PAUSES)
        text += process_metrics()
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
    ) -> dict[str, Any]:
        need_admin(x_admin_key)
        return {
            "token": hub_of(name).room.tokens.issue(body.player_name, body.ttl_s),
            "player_name": body.player_name,
            "ttl_s": body.ttl_s,
        }

    @app.delete("/rooms/{name}/tokens/{token}", status_code=204)
    async def revoke_token(
        name: str, token: str, x_admin_key: str | None = Header(default=None)
    ) -> Response:
        need_admin(x_admin_key)
        if not hub_of(name).room.tokens.revoke(token):
            raise HTTPException(404, f"room {name!r} has no such token (or it expired)")
        return Response(status_code=204)

    recordings = add_recording_routes(app, server, need_admin)

    @app.websocket("/ws/{name}")
    async def ws(websocket: WebSocket, name: str) -> None:
        await websocket.accept()
        hub = server.hubs.get(name)
        session = Session(websocket, hub, server.avatars, clock, server.limits)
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


def uvicorn_config(app: FastAPI, host: str, port: int, **options: Any) -> Any:
    """uvicorn's configuration for the service: the sans-I/O websockets implementation
    and a frame size cap a little above the protocol's. `options` go to uvicorn.Config."""
    import uvicorn

    settings: dict[str, Any] = {
        "ws": "websockets-sansio",
        "ws_max_size": WS_MAX_SIZE,
        "log_level": "warning",
    }
    settings.update(options)
    return uvicorn.Config(app, host=host, port=port, **settings)


class BackgroundServer:
    """The service under uvicorn in a thread of its own: for tests, benchmarks and demos.

        with BackgroundServer(ServerConfig(rooms=())) as bg:
            httpx.get(bg.url + "/healthz"); Link(bg.ws_url("demo"))

    Port 0 (the default) takes a free ephemeral port; `port` says which one it got.
    `server` is the application state (rooms by name, for white-box checks).
    """

    def __init__(
        self,
        config: ServerConfig | None = None,
        *,
        host: str = "127.0.0.1",
        port: int = 0,
        clock: Callable[[], float] = time.monotonic,
        limits: Limits | None = None,
        start_timeout: float = 30.0,
        **options: Any,
    ) -> None:
        import uvicorn

        self.app = create_app(config, clock, limits)
        self.server: Server = self.app.state.server
        self.host = host
        self._sock = socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET)
        self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self._sock.bind((host, port))  # bound here: the port is known before the start
        self.port: int = self._sock.getsockname()[1]
        self._uvicorn = uvicorn.Server(uvicorn_config(self.app, host, self.port, **options))
        self._timeout = start_timeout
        self._thread: threading.Thread | None = None
        self._failure: BaseException | None = None

    @property
    def url(self) -> str:
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"http://{host}:{self.port}"

    def ws_url(self, room: str) -> str:
        return "ws" + self.url.removeprefix("http") + f"/ws/{room}"

    def _serve(self) -> None:
        try:
            self._uvicorn.run(sockets=[self._sock])
        except BaseException as e:  # reported by start()
            self._failure = e

    def start(self) -> BackgroundServer:
        self._thread = threading.Thread(target=self._serve, name="pliant-server", daemon=True)
        self._thread.start()
        deadline = time.monotonic() + self._timeout
        while not self._uvicorn.started:
            if not self._thread.is_alive() or time.monotonic() > deadline:
                self.stop()
                raise ConfigError(f"the server did not start: {self._failure!r}")
            time.sleep(0.01)
        return self

    def stop(self) -> None:
        self._uvicorn.should_exit = True
        if self._thread is not None:
            self._thread.join(timeout=self._timeout)
            self._thread = None
        self._sock.close()

    def __enter__(self) -> BackgroundServer:
        return self.start()

    def __exit__(
        self,
        kind: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.stop()
