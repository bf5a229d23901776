"""REST routes of recordings: start, list and stop a room's recording (admin key needed
to start and stop). Files go under $PLIANT_RECORDINGS_DIR (default ./recordings)."""

from __future__ import annotations

import asyncio
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

from fastapi import FastAPI, Header, HTTPException
from pydantic import BaseModel, Field

from pliant.server.recording import NAME_PATTERN, Recordings

if TYPE_CHECKING:
    from pliant.server.service import Server


class RecordingRequest(BaseModel):
    name: str | None = Field(
        default=None,
        pattern=NAME_PATTERN.pattern,
        description="file name without suffix; omitted: room, UTC time and a nonce",
    )


def add_recording_routes(
    app: FastAPI, server: Server, need_admin: Callable[[str | None], None]
) -> Recordings:
    """Add the routes to `app`; -> the recordings (stop them all at shutdown)."""
    recordings = Recordings()

    def room_of(name: str) -> Any:
        hub = server.hubs.get(name)
        if hub is None:
            raise HTTPException(404, f"no room {name!r}")
        return hub.room

    @app.post("/rooms/{name}/recordings", status_code=201)
    async def start_recording(
        name: str,
        body: RecordingRequest | None = None,
        x_admin_key: str | None = Header(default=None),
    ) -> dict[str, Any]:
        """Record the room's snapshot stream (every avatar and prop) to a new file."""
        need_admin(x_admin_key)
        room = room_of(name)
        rec = await asyncio.to_thread(recordings.start, room, body.name if body else None)
        return rec.summary().to_dict()

    @app.get("/rooms/{name}/recordings")
    async def list_recordings(name: str) -> list[dict[str, Any]]:
        room_of(name)
        return [s.to_dict() for s in recordings.of_room(name)]

    @app.delete("/rooms/{name}/recordings/{rec_id}")
    async def stop_recording(
        name: str, rec_id: str, x_admin_key: str | None = Header(default=None)
    ) -> dict[str, Any]:
        """Stop a recording: what was queued is written, the file closed; -> its summary."""
        need_admin(x_admin_key)
        rec = recordings.active.get(rec_id)
        if rec is None or rec.room.name != name:
            raise HTTPException(404, f"room {name!r} has no running recording {rec_id!r}")
        summary = await asyncio.to_thread(recordings.stop, rec_id)
        assert summary is not None
        return summary.to_dict()

    return recordings
