"""The service under uvicorn: its configuration and a server that says Bye to every
player before it shuts down."""

from __future__ import annotations

import asyncio
import logging
import socket
from typing import Any

import uvicorn
from fastapi import FastAPI

from pliant.server.service import Server
from pliant.shared.protocol import MAX_MESSAGE_BYTES

log = logging.getLogger("pliant.server")

#: uvicorn refuses (closes with 1009) WebSocket messages above this; the protocol's own
#: limit, MAX_MESSAGE_BYTES, is answered with Error too_large below it.
WS_MAX_SIZE = 4 * MAX_MESSAGE_BYTES


def uvicorn_config(app: FastAPI, host: str, port: int, **options: Any) -> uvicorn.Config:
    """uvicorn's configuration for the service: the sans-I/O websockets implementation,
    a frame size cap a little above the protocol's and the shutdown grace period of the
    server's configuration: the Byes take its first half (`PliantUvicorn.shutdown`),
    uvicorn's wait for the connections to close the second, so that the whole stays
    within it (and within a container's stop timeout above it). `options` go to
    uvicorn.Config."""
    server: Server = app.state.server
    settings: dict[str, Any] = {
        "ws": "websockets-sansio",
        "ws_max_size": WS_MAX_SIZE,
        "ws_per_message_deflate": False,  # frames are entropy-coded: `pliant bench codec`
        "log_level": "warning",
        "timeout_graceful_shutdown": server.config.shutdown_grace_s / 2,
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
