"""VRM files for pages: uploaded once, kept by their SHA-256, served by it.

    PUT  /vrm            the file's bytes as the body -> 201 {"sha256", "bytes"} (200 if known)
    GET  /vrm/{sha256}   the file (model/gltf-binary); HEAD says whether it is here
    GET  /rooms/{name}/vrm   {player id: sha256} of the players whose avatar has a VRM

A file is refused before it is kept: over `MAX_VRM_BYTES` (32 MiB) with 413 as soon
as the body passes the limit, one the VRM reader cannot use with 400 and the reader's
message (what is wrong). The store holds at most `max_files` files, the least recently
used going first.
"""

from __future__ import annotations

import asyncio
import hashlib
import threading
from collections import OrderedDict
from collections.abc import Callable, Mapping
from typing import Any

from fastapi import APIRouter, HTTPException, Request, Response

from pliant.shared.vrm import MAX_VRM_BYTES, VrmError, read_vrm_bytes

MEDIA_TYPE = "model/gltf-binary"
DEFAULT_MAX_FILES = 64


class VrmStore:
    """Checked VRM files by hex SHA-256 (thread-safe)."""

    def __init__(self, max_files: int = DEFAULT_MAX_FILES, max_bytes: int = MAX_VRM_BYTES):
        self.max_files = max_files
        self.max_bytes = max_bytes
        self._files: OrderedDict[str, bytes] = OrderedDict()
        self._lock = threading.Lock()

    def __contains__(self, sha: object) -> bool:
        with self._lock:
            return sha in self._files

    def get(self, sha: str) -> bytes | None:
        with self._lock:
            data = self._files.get(sha)
            if data is not None:
                self._files.move_to_end(sha)
            return data

    def put(self, data: bytes, name: str = "upload.vrm") -> tuple[str, bool]:
        """Check and keep a file; (its sha256, whether it is new). VrmError if unusable."""
        if len(data) > self.max_bytes:
            raise VrmError(name, f"{len(data)} bytes; at most {self.max_bytes} are accepted")
        sha = hashlib.sha256(data).hexdigest()
        if sha in self:
            return sha, False
        try:
            read_vrm_bytes(data, name)  # raises VrmError saying what is wrong
        except VrmError:
            raise
        except Exception as e:  # a fault the reader did not foresee: still the file's
            raise VrmError(name, f"unreadable: {type(e).__name__}: {e}") from None
        with self._lock:
            self._files[sha] = data
            while len(self._files) > self.max_files:
                self._files.popitem(last=False)
        return sha, True


async def _body(request: Request, limit: int) -> bytes:
    declared = request.headers.get("content-length")
    if declared is not None and declared.isdigit() and int(declared) > limit:
        raise HTTPException(413, f"the file has {declared} bytes; at most {limit} are accepted")
    chunks: list[bytes] = []
    size = 0
    async for chunk in request.stream():
        size += len(chunk)
        if size > limit:
            raise HTTPException(
                413, f"the file has more than {limit} bytes; that many are accepted"
            )
        chunks.append(chunk)
    return b"".join(chunks)


def vrm_router(store: VrmStore, players: Callable[[str], Mapping[int, Any] | None]) -> APIRouter:
    """The routes above; `players(room)` gives a room's players by id (None: no such room)."""
    router = APIRouter()

    @router.put("/vrm")
    async def upload(request: Request, name: str = "upload.vrm") -> Response:
        data = await _body(request, store.max_bytes)
        try:
            sha, new = await asyncio.to_thread(store.put, data, name[:64])
        except VrmError as e:
            raise HTTPException(400, str(e)) from None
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
        found = players(name)
        if found is None:
            raise HTTPException(404, f"no room {name!r}")
        out: dict[str, str] = {}
        for pid, p in list(found.items()):
            sha = p.avatar.description.vrm
            if sha is not None and sha in store:
                out[str(pid)] = sha
        return out

    return router
