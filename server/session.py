"""One WebSocket connection: bytes in and out of the sans-I/O ServerConnection.

The session authenticates, joins its player to the room, feeds the player's
jitter buffer and sends what the connection queues. It addresses its own
player only: nothing it receives names another player.
"""

from __future__ import annotations

import asyncio
import contextlib
import threading
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import numpy as np
from fastapi import WebSocket
from starlette.websockets import WebSocketState

from pliant.server.player import Player
from pliant.server.room import JoinError
from pliant.shared.avatar import AvatarDescription, AvatarModel, build_avatar
from pliant.shared.config import Method
from pliant.shared.errors import PliantError
from pliant.shared.protocol import (
    Bye,
    Error,
    ErrorCode,
    Hello,
    Limits,
    Ping,
    PlayerId,
    Pong,
    Refuse,
    ServerConnection,
    State,
    Upstream,
    Welcome,
    encode,
)

if TYPE_CHECKING:
    from pliant.server.app import Hub

MAX_QUEUED_FRAMES = 240  # about 4 s of snapshots: a client this far behind is dropped


class AvatarCache:
    """Built avatars by model hash, so that a returning client may send the hash alone."""

    def __init__(self, size: int = 256) -> None:
        self._by_hash: dict[str, AvatarModel] = {}
        self._size = size
        self._lock = threading.Lock()

    def get(self, model_hash: str) -> AvatarModel | None:
        with self._lock:
            return self._by_hash.get(model_hash)

    async def build(self, description: dict[str, Any]) -> AvatarModel:
        desc = AvatarDescription.from_dict(description)
        avatar = await asyncio.to_thread(build_avatar, desc)
        with self._lock:
            if len(self._by_hash) >= self._size:
                self._by_hash.pop(next(iter(self._by_hash)))
            self._by_hash[avatar.hash] = avatar
        return avatar


class Session:
    def __init__(
        self, ws: WebSocket, hub: Hub | None, avatars: AvatarCache, clock: Callable[[], float]
    ):
        self.ws = ws
        self.hub = hub
        self.avatars = avatars
        self.clock = clock
        self.conn = ServerConnection(clock=clock, limits=Limits())
        self.player: Player | None = None
        self.spectator = False
        self._said_bye = False
        self._queue: asyncio.Queue[bytes] = asyncio.Queue()
        self._writer: asyncio.Task[None] | None = None

    @property
    def ready(self) -> bool:
        return self.conn.state is State.OPEN

    # --- sending ------------------------------------------------------------

    def flush_nowait(self) -> None:
        """Move what the connection queued to the writer; drop a client that cannot keep up."""
        frames = self.conn.data_to_send()
        if self.hub is not None:
            self.hub.room.metrics.bytes_out += sum(len(f) for f in frames)
        for f in frames:
            self._queue.put_nowait(f)
        if self._queue.qsize() > MAX_QUEUED_FRAMES and self.conn.state is not State.CLOSED:
            self.conn.close("the client does not keep up with the snapshots", 1008)
        if self._writer is None:
            self._writer = asyncio.create_task(self._write())

    async def _write(self) -> None:
        while True:
            frame = await self._queue.get()
            if self.ws.application_state is not WebSocketState.CONNECTED:
                return
            try:
                await self.ws.send_bytes(frame)
            except Exception:  # the peer went away; the reader notices
                return

    async def refuse(self, code: str, message: str) -> None:
        await self.ws.send_bytes(encode(Refuse(code, message)))
        await self.ws.close(1000)

    async def close(self, reason: str) -> None:
        if self.conn.state is not State.CLOSED:
            self.conn.send(Bye(reason))
            self.conn.close(reason)
        self.flush_nowait()
        await self._drain()
        with contextlib.suppress(Exception):
            await self.ws.close(1000)

    async def _drain(self, timeout: float = 1.0) -> None:
        with contextlib.suppress(TimeoutError):
            async with asyncio.timeout(timeout):
                while not self._queue.empty():
                    await asyncio.sleep(0.005)

    # --- receiving -----------------------------------------------------------

    async def serve(self) -> None:
        assert self.hub is not None
        metrics = self.hub.room.metrics
        while self.conn.state is not State.CLOSED:
            message = await self.ws.receive()
            if message["type"] == "websocket.disconnect":
                self.conn.receive_eof()
                break
            data = message.get("bytes")
            if data is None:
                errors = self.conn.error_count
                self.conn.receive_data(b"\xc1")  # a text frame: counted like any malformed frame
                metrics.rejected += self.conn.error_count - errors
                self.flush_nowait()
                continue
            metrics.bytes_in += len(data)
            errors = self.conn.error_count
            self.conn.receive_data(data)
            for event in self.conn.events_received():
                await self._handle(event)
            metrics.rejected += self.conn.error_count - errors
            self.flush_nowait()
        await self._drain()
        code = self.conn.close_code or 1000
        with contextlib.suppress(Exception):
            await self.ws.close(code if 1000 <= code < 5000 and code != 1006 else 1000)

    async def _handle(self, event: object) -> None:
        assert self.hub is not None
        room = self.hub.room
        if isinstance(event, Hello):
            await self._hello(event)
        elif isinstance(event, Upstream) and self.player is not None:
            nq = event.targets.shape[1]
            nv = None if event.torques is None else event.torques.shape[1]
            want = self.player.avatar.nv
            if nq != want or (nv is not None and nv != want):
                self.conn.send(
                    Error(ErrorCode.BAD_SHAPE, f"your avatar has {want} DoFs; got {nq} targets")
                )
                self.conn.error_count += 1
                return
            room.push(self.player.player_id, event, self.clock())
        elif isinstance(event, Ping):
            self.conn.send(Pong(event.client_time, room.server_time))
        elif isinstance(event, Bye):
            self._said_bye = True

    def _welcome(self, p: Player) -> Welcome:
        room = self.hub.room  # type: ignore[union-attr]
        idx = room.sim.index(p.player_id)
        return Welcome(
            player_id=PlayerId(p.player_id),
            resume_id=p.resume_id,
            avatar_mjcf=p.avatar.mjcf,
            avatar_hash=p.avatar.hash,
            timestep=room.config.timestep,
            gains={"kp": idx.kp.copy(), "kv": idx.kv.copy()},
            joint_names=p.avatar.joint_names,
            server_step=room.tick,
            server_time=room.server_time,
            snapshot_rate=room.config.snapshot_rate,
            torque_limits=p.avatar.torque_limit.copy(),
        )

    async def _hello(self, hello: Hello) -> None:
        room = self.hub.room  # type: ignore[union-attr]
        if hello.mode == "spectator":
            self.spectator = True
            self.conn.send(
                Welcome(
                    PlayerId(0),
                    "spectator",
                    "",
                    "0" * 64,
                    room.config.timestep,
                    {},
                    (),
                    room.tick,
                    room.server_time,
                    room.config.snapshot_rate,
                    np.zeros(0),
                )
            )
            return
        if room.config.require_token and not room.tokens.check(hello.token, hello.player_name):
            self.conn.send(
                Refuse(ErrorCode.BAD_TOKEN, "this room needs a join token for your player name")
            )
            return
        if hello.resume_id is not None:
            p = room.resume(hello.resume_id)
            if p is None:
                self.conn.send(Refuse(ErrorCode.BAD_RESUME, "no avatar waits under that resume_id"))
                return
            self.player = p
            self.conn.send(self._welcome(p))
            return
        try:
            if hello.avatar is not None:
                avatar = await self.avatars.build(dict(hello.avatar))
            else:
                found = self.avatars.get(hello.avatar_hash or "")
                if found is None:
                    self.conn.send(
                        Refuse(
                            ErrorCode.UNKNOWN_AVATAR, "unknown avatar_hash: send the description"
                        )
                    )
                    return
                avatar = found
            method = Method.parse(hello.method)
            self.player = await room.join(hello.player_name, avatar, method, hello.mode)
        except JoinError as e:
            self.conn.send(Refuse(e.code, str(e)))
            return
        except PliantError as e:
            self.conn.send(Refuse(ErrorCode.BAD_AVATAR, str(e)[:1000]))
            return
        self.conn.send(self._welcome(self.player))

    async def finish(self) -> None:
        """After the connection: a Bye leaves the room, a drop keeps the avatar for resume_s."""
        if self._writer is not None:
            self._writer.cancel()
        if self.player is None or self.hub is None:
            return
        if self._said_bye:
            await self.hub.room.leave(self.player.player_id)
        else:
            self.hub.room.disconnected(self.player.player_id)
