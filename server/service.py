"""The application state: rooms by name (each a Hub), the avatar cache, the connection
gate, the VRM store; creating and deleting rooms and the snapshot broadcast of each."""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import time
from collections.abc import Callable
from typing import Any

from pydantic import BaseModel, Field

from pliant.server.config import RoomConfig, ServerConfig
from pliant.server.gate import ConnectionGate
from pliant.server.hub import Hub, newest, say_bye, send_snapshot
from pliant.server.room import Room
from pliant.server.session import AvatarCache
from pliant.server.vrm_routes import worn_vrms
from pliant.server.vrm_store import VrmStore
from pliant.shared.errors import ConfigError, PliantError
from pliant.shared.protocol import Limits, Snapshot
from pliant.shared.room.model import Placement
from pliant.shared.room.scene import Scene


class RoomSpec(BaseModel):
    name: str = Field(pattern=r"^[A-Za-z0-9_-]{1,32}$")
    scene: str | dict[str, Any] = "paper"
    config: dict[str, Any] = Field(default_factory=dict)
    spawns: list[tuple[float, float, float]] | None = None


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
        #: [s] the event loop's lateness so far (app.py sets its heartbeat's): frames a
        #: connection sent while the loop could not read are not held against its limits
        self.loop_stalled: Callable[[], float] | None = None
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
            echoes = room.applied_steps()  # on the physics thread: as of this snapshot

            def put() -> None:
                if hub.snapshots.full():
                    hub.snapshots.get_nowait()  # a stalled loop: drop the oldest
                hub.snapshots.put_nowait((snap, echoes))

            with contextlib.suppress(RuntimeError):  # the loop is closing
                loop.call_soon_threadsafe(put)

        room.on_snapshot(deliver)
        room.on_failure(lambda e: say_bye(loop, hub, "the room has stopped: its physics failed"))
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
            snap, echoes = newest(hub, await hub.snapshots.get())
            room = hub.room
            try:
                send_snapshot(hub, snap, echoes)
            except Exception:  # a bug: keep the room's stream going, say so once
                hub.failures.failed(room, "broadcasting a snapshot", self.clock())
            try:  # whatever became of the snapshot: players whose time is up go
                for pid in await room.expire():
                    hub.player_tokens.pop(pid, None)
                hub.resets.report(room, self.clock())
            except Exception:
                hub.failures.failed(room, "expiring players", self.clock())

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
