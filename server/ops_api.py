"""Routes for operators on the service's own port: `/healthz` and `/metrics`
(Prometheus text). The same health is answered from a thread of its own on
`ServerConfig.health_port` (server/health.py), which a busy event loop cannot delay."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, HTTPException
from fastapi.responses import PlainTextResponse, Response

from pliant.server.gcwatch import GC_PAUSES
from pliant.server.health import health
from pliant.server.metrics import render
from pliant.server.process_metrics import process_metrics
from pliant.server.service import Server


def ops_router(server: Server) -> APIRouter:
    router = APIRouter()

    @router.get("/healthz")
    async def healthz() -> dict[str, Any]:
        status, body = health(server.hubs)  # the loop answers: it runs
        if status != 200:
            raise HTTPException(status, body["detail"])
        return body

    @router.get("/metrics", response_class=PlainTextResponse)
    async def metrics() -> Response:
        for hub in server.hubs.values():  # the latest resets, by reason
            hub.resets.report(hub.room, server.clock())
        text = render(((n, h.room.metrics) for n, h in server.hubs.items()), GC_PAUSES)
        text += process_metrics()
        return PlainTextResponse(text, media_type="text/plain; version=0.0.4")

    return router
