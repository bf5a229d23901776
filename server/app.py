"""The HTTP and WebSocket service: FastAPI routes around the rooms.

REST: rooms (create, list, info, delete, geometry, tokens: server/rooms_api.py),
recordings (server/recording_api.py), VRM files (server/vrm_store.py), /healthz and
/metrics (server/ops_api.py; health also from its own thread and port, server/health.py),
OpenAPI at /docs. WebSocket: /ws/{room} (server/ws_api.py), binary frames of the protocol
in docs/protocol.md. The pages: server/pages.py. The application state: server/service.py;
under uvicorn: server/serve.py.
"""

from __future__ import annotations

import asyncio
import contextlib
import os
import socket
import threading
import time
from collections.abc import AsyncIterator, Callable
from types import TracebackType
from typing import Any

from fastapi import FastAPI, Request
from fastapi.responses import JSONResponse

from pliant.server.agones import AgonesSettings, for_server
from pliant.server.config import ServerConfig
from pliant.server.gcwatch import GC_PAUSES
from pliant.server.health import HealthResponder, LoopBeat
from pliant.server.hub import Hub
from pliant.server.ops_api import ops_router
from pliant.server.pages import pages_router
from pliant.server.recording_api import add_recording_routes
from pliant.server.rooms_api import admin_check, rooms_router
from pliant.server.serve import WS_MAX_SIZE, PliantUvicorn, uvicorn_config, uvicorn_server
from pliant.server.service import RoomExists, RoomSpec, Server
from pliant.server.vrm_routes import vrm_router
from pliant.server.ws_api import TransportOf, ws_router
from pliant.shared.errors import ConfigError, PliantError
from pliant.shared.protocol import Limits

__all__ = [
    "WS_MAX_SIZE",
    "BackgroundServer",
    "Hub",
    "PliantUvicorn",
    "RoomExists",
    "RoomSpec",
    "Server",
    "create_app",
    "uvicorn_config",
    "uvicorn_server",
]


def create_app(
    config: ServerConfig | None = None,
    clock: Callable[[], float] = time.monotonic,
    limits: Limits | None = None,
) -> FastAPI:
    """The service. `limits` are the per-connection rate limits (protocol defaults)."""
    cfg = config or ServerConfig()
    server = Server(cfg, clock, limits)
    beat = LoopBeat()
    server.loop_stalled = beat.stalled  # the rate limits forgive the loop's own stalls
    need_admin = admin_check(cfg.admin_key)

    @contextlib.asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        GC_PAUSES.install()
        beating = asyncio.create_task(beat.run(), name="loop-beat")
        health = None
        if cfg.health_port is not None:
            health = HealthResponder(server.hubs, beat, cfg.host, cfg.health_port).start()
        app.state.health = health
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
        if health is not None:
            await asyncio.to_thread(health.stop)
        beating.cancel()

    app = FastAPI(
        title="Pliant",
        version="0.1.0",
        lifespan=lifespan,
        description="Rooms of physically responsive avatars. WebSocket protocol: docs/protocol.md.",
    )
    app.state.server = server
    app.state.health = None
    app.add_middleware(TransportOf)

    @app.exception_handler(PliantError)
    async def pliant_error(request: Request, exc: PliantError) -> JSONResponse:
        status = 409 if isinstance(exc, RoomExists) else 400
        return JSONResponse({"detail": str(exc)}, status_code=status)

    app.include_router(ops_router(server))
    app.include_router(rooms_router(server, need_admin))
    recordings = add_recording_routes(app, server, need_admin)
    # PUT /vrm, GET/HEAD /vrm/{sha256}, GET /rooms/{name}/vrm: server/vrm_routes.py
    app.include_router(vrm_router(server.vrms, server.hubs, cfg.admin_key, clock))
    app.include_router(ws_router(server))
    app.include_router(pages_router())
    return app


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

    @property
    def health_url(self) -> str | None:
        """The health responder's /healthz (ServerConfig.health_port), once started."""
        health: HealthResponder | None = self.app.state.health
        if health is None:
            return None
        host = f"[{health.host}]" if ":" in health.host else health.host
        return f"http://{host}:{health.port}/healthz"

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
