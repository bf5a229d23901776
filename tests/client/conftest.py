"""A scripted server for the client's tests: a real websocket on loopback that answers a
Hello the way a test tells it to (a Welcome, a Refuse, or nothing), through the protocol's
own ServerConnection, and records what the client sent."""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import AsyncIterator, Callable
from dataclasses import dataclass, field
from types import SimpleNamespace

import pytest
from websockets.asyncio.server import ServerConnection as WebSocket
from websockets.asyncio.server import serve

from pliant.shared.avatar import TIMESTEP, AvatarModel
from pliant.shared.protocol import Hello, Message, ServerConnection, Welcome
from pliant.shared.protocol.messages import PlayerId

Answer = Callable[[Hello], Message | None]  # None: say nothing and keep the socket open


@dataclass
class Scripted:
    """What the scripted server saw: every message per connection, in order."""

    url: str
    connections: list[list[Message]] = field(default_factory=list)
    closed: asyncio.Event = field(default_factory=asyncio.Event)  # a connection ended


def welcome_for(avatar: AvatarModel, avatar_hash: str | None = None) -> Welcome:
    """The Welcome a real server would send for `avatar` (or one claiming another hash)."""
    return Welcome(
        player_id=PlayerId(1),
        resume_id="resume-1",
        avatar_mjcf=avatar.mjcf,
        avatar_hash=avatar_hash or avatar.hash,
        timestep=TIMESTEP,
        gains={"kp": avatar.kp, "kv": avatar.kv},
        joint_names=avatar.joint_names,
        server_step=0,
        server_time=0.0,
        snapshot_rate=60.0,
        torque_limits=avatar.torque_limit,
    )


@contextlib.asynccontextmanager
async def scripted_server(answer: Answer) -> AsyncIterator[Scripted]:
    """`async with scripted_server(answer) as srv:` a server at srv.url (any room)."""
    seen: list[list[Message]] = []
    state = Scripted("", seen)

    async def handle(ws: WebSocket) -> None:
        conn = ServerConnection()
        mine: list[Message] = []
        seen.append(mine)
        try:
            async for frame in ws:
                assert isinstance(frame, bytes)
                conn.receive_data(frame)
                for msg in conn.events_received():
                    mine.append(msg)
                    if isinstance(msg, Hello):
                        reply = answer(msg)
                        if reply is not None:
                            conn.send(reply)
                for out in conn.data_to_send():
                    await ws.send(out)
        finally:
            state.closed.set()

    async with serve(handle, "127.0.0.1", 0) as server:
        port = next(iter(server.sockets)).getsockname()[1]
        state.url = f"ws://127.0.0.1:{port}/ws/test"
        yield state


@pytest.fixture
def fake_server() -> SimpleNamespace:
    """The helpers, handed out by a fixture since test modules do not import each other:
    `fake_server.serve(answer)` and `fake_server.welcome(avatar, hash=None)`."""
    return SimpleNamespace(serve=scripted_server, welcome=welcome_for)
