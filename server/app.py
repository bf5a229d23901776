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
import os
import socket
import threading
import time
from collections.abc import AsyncIterator, Callable
from dataclasses import dataclass, field
from importlib import resources
from types import TracebackType
from typing import Any

import uvicorn
from fastapi import FastAPI, Header, HTTPException, Request, WebSocket, WebSocketDisconnect
from fastapi.responses import HTMLResponse, JSONResponse, PlainTextResponse, Response
from pydantic import BaseModel, Field
from starlette.types import ASGIApp, Receive, Scope, Send

from pliant.server.agones import AgonesSettings, for_server
from pliant.server.auth import MAX_TOKEN_TTL_S, admin_ok
from pliant.server.config import RoomConfig, ServerConfig
from pliant.server.gate import ConnectionGate
from pliant.server.gcwatch import GC_PAUSES
from pliant.server.metrics import render
from pliant.server.process_metrics import process_metrics
from pliant.server.recording_api import add_recording_routes
from pliant.server.reports import FailureLog, ResetReport
from pliant.server.room import Room
from pliant.server.session import TRANSPORT_KEY, AvatarCache, Session
from pliant.server.vrm_routes import vrm_router, worn_vrms
from pliant.server.vrm_store import VrmStore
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
    """A room and the connections watching it.

    claims: join token -> the connection holding it (a token admits one at a time);
    player_tokens: player id -> the token its player joined with (a resume must show it).
    """

    room: Room
    sessions: set[Session] = field(default_factory=set)
    snapshots: asyncio.Queue[Snapshot] = field(default_factory=lambda: asyncio.Queue(maxsize=8))
    task: asyncio.Task[None] | None = None
    closing: set[asyncio.Future[None]] = field(default_factory=set)  # Byes under way
    claims: dict[str, Session] = field(default_factory=dict)
    player_tokens: dict[int, str | None] = field(default_factory=dict)
    resets: ResetReport = field(default_factory=ResetReport)
    failures: FailureLog = field(default_factory=FailureLog)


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
        self.gate = ConnectionGate(
            config.connections_per_s, config.connection_burst, config.max_handshakes
        )
        self.vrms = VrmStore(in_use=lambda: worn_vrms(self.hubs))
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
        room.on_failure(lambda e: _say_bye(loop, hub, "the room has stopped: its physics failed"))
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
            room = hub.room
            try:
                self._send_snapshot(hub, snap)
            except Exception:  # a bug: keep the room's stream going, say so once
                hub.failures.failed(room, "broadcasting a snapshot", self.clock())
            try:  # whatever became of the snapshot: players whose time is up go
                for pid in await room.expire():
                    hub.player_tokens.pop(pid, None)
                hub.resets.report(room, self.clock())
            except Exception:
                hub.failures.failed(room, "expiring players", self.clock())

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
        for group, message in ((going, snap), (fresh, dataclasses.replace(snap, full=True))):
            if not group:
                continue
            try:
                broadcast(message, [s.conn for s in group])
            except Exception:  # one kind of frame failed: the other still goes out
                hub.failures.failed(hub.room, "encoding a snapshot", time.monotonic())
        for s in going + fresh:
            s.snapshots_sent += 1
        for s in list(hub.sessions):
            s.flush_nowait()

    async def revoked(self, hub: Hub, token: str) -> None:
        """A token was revoked: the connections admitted with it are closed (Bye "token
        revoked") and their players leave the room, a waiting (dropped) one too."""
        hub.claims.pop(token, None)
        holders = [s for s in list(hub.sessions) if s.token == token]
        await asyncio.gather(*(s.close("token revoked") for s in holders))
        gone = [pid for pid, t in list(hub.player_tokens.items()) if t == token]
        for pid in gone:
            await hub.room.leave(pid)
            hub.player_tokens.pop(pid, None)

    async def goodbye(self, reason: str = "the server is shutting down") -> None:
        """Say Bye to every connection of every room (on SIGTERM, before uvicorn closes the
        sockets with 1012) and close them."""
        sessions = [s for hub in self.hubs.values() for s in list(hub.sessions)]
        await asyncio.gather(*(s.close(reason) for s in sessions), return_exceptions=True)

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
        agones_settings = AgonesSettings.from_environ(os.environ)  # PLIANT_AGONES=1
        agones = agones_settings and for_server(server.hubs, cfg.host, cfg.port, agones_settings)
        if agones:
            await agones.start()
        yield
        if agones:
            await agones.stop()
        await asyncio.to_thread(recordings.stop_all)
        await server.shutdown()

    app = FastAPI(
        title="Pliant",
        version="0.1.0",
        lifespan=lifespan,
        description="Rooms of physically responsive avatars. WebSocket protocol: docs/protocol.md.",
    )
    app.state.server = server
    app.add_middleware(TransportOf)
    app.include_router(vrm_router(server.vrms, server.hubs, cfg.admin_key, clock))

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
        for hub in server.hubs.values():  # the latest resets, by reason
            hub.resets.report(hub.room, clock())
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
        hub = hub_of(name)
        if not hub.room.tokens.revoke(token):
            raise HTTPException(404, f"room {name!r} has no such token (or it expired)")
        await server.revoked(hub, token)
        return Response(status_code=204)

    recordings = add_recording_routes(app, server, need_admin)

    @app.websocket("/ws/{name}")
    async def ws(websocket: WebSocket, name: str) -> None:
        address = websocket.client.host if websocket.client else "unknown"
        now = clock()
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
            websocket, hub, server.avatars, clock, server.limits, answered=server.gate.answered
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

    @app.get("/perform", response_class=HTMLResponse)
    async def perform() -> Response:
        """The performer page (web/src/perform.js): /perform?room=R."""
        page = static / "perform.html"
        if not page.is_file():
            return HTMLResponse(
                "<h1>Pliant</h1><p>The page is not built: run <code>make web</code>.</p>", 503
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
            "wasm": "application/wasm",
        }
        return Response(
            f.read_bytes(), media_type=kind.get(path.rsplit(".", 1)[-1], "application/octet-stream")
        )

    return app


def _say_bye(loop: asyncio.AbstractEventLoop, hub: Hub, reason: str) -> None:
    """From any thread: Bye to every connection of the hub (its room has closed)."""

    def bye() -> None:
        for s in list(hub.sessions):
            hub.closing.add(task := asyncio.ensure_future(s.close(reason)))
            task.add_done_callback(hub.closing.discard)

    with contextlib.suppress(RuntimeError):  # the loop is closing
        loop.call_soon_threadsafe(bye)


def uvicorn_config(app: FastAPI, host: str, port: int, **options: Any) -> uvicorn.Config:
    """uvicorn's configuration for the service: the sans-I/O websockets implementation,
    a frame size cap a little above the protocol's and the shutdown grace period of the
    server's configuration. `options` go to uvicorn.Config."""
    server: Server = app.state.server
    settings: dict[str, Any] = {
        "ws": "websockets-sansio",
        "ws_max_size": WS_MAX_SIZE,
        "log_level": "warning",
        "timeout_graceful_shutdown": server.config.shutdown_grace_s,
    }
    settings.update(options)
    return uvicorn.Config(app, host=host, port=port, **settings)


class PliantUvicorn(uvicorn.Server):
    """uvicorn's server, saying Bye to every player before it shuts down (SIGTERM, SIGINT,
    `should_exit`): uvicorn alone would close each WebSocket with 1012 and no Bye."""

    def __init__(self, config: uvicorn.Config) -> None:
        super().__init__(config)
        app = config.app
        self.pliant: Server = app.state.server  # type: ignore[union-attr]

    async def shutdown(self, sockets: list[socket.socket] | None = None) -> None:
        grace = self.pliant.config.shutdown_grace_s
        try:
            async with asyncio.timeout(grace / 2):
                await self.pliant.goodbye()
        except TimeoutError:
            log.warning("not every connection took its Bye within %.1f s", grace / 2)
        await super().shutdown(sockets)


def uvicorn_server(app: FastAPI, host: str, port: int, **options: Any) -> PliantUvicorn:
    """The service under uvicorn (`run()` it): see `uvicorn_config` and `PliantUvicorn`."""
    return PliantUvicorn(uvicorn_config(app, host, port, **options))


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
        self.app = create_app(config, clock, limits)
        self.server: Server = self.app.state.server
        self.host = host
        self._sock = socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET)
        self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self._sock.bind((host, port))  # bound here: the port is known before the start
        self.port: int = self._sock.getsockname()[1]
        self._uvicorn = uvicorn_server(self.app, host, self.port, **options)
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
