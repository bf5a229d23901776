"""The built web pages: the spectator page at /, the performer page at /perform, and
their assets under /static (`make web` builds them into server/static)."""

from __future__ import annotations

from importlib import resources

from fastapi import APIRouter, HTTPException
from fastapi.responses import HTMLResponse, Response

MEDIA_TYPES = {
    "js": "text/javascript",
    "css": "text/css",
    "map": "application/json",
    "html": "text/html",
    "wasm": "application/wasm",
}


def pages_router() -> APIRouter:
    router = APIRouter()
    static = resources.files("pliant.server") / "static"

    @router.get("/", response_class=HTMLResponse)
    async def index() -> Response:
        page = static / "index.html"
        if not page.is_file():
            return HTMLResponse(
                "<h1>Pliant</h1><p>The spectator page is not built: run <code>make web</code>.</p>",
                503,
            )
        return HTMLResponse(page.read_text())

    @router.get("/perform", response_class=HTMLResponse)
    async def perform() -> Response:
        """The performer page (web/src/perform.js): /perform?room=R."""
        page = static / "perform.html"
        if not page.is_file():
            return HTMLResponse(
                "<h1>Pliant</h1><p>The page is not built: run <code>make web</code>.</p>", 503
            )
        return HTMLResponse(page.read_text())

    @router.get("/static/{path}")
    async def asset(path: str) -> Response:
        f = static / path
        if "/" in path or path.startswith(".") or not f.is_file():
            raise HTTPException(404, "no such file")
        kind = MEDIA_TYPES.get(path.rsplit(".", 1)[-1], "application/octet-stream")
        return Response(f.read_bytes(), media_type=kind)

    return router
