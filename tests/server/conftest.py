"""Fixtures of the room-server tests: a real uvicorn server on loopback, rooms made through
the REST API, and a frame-level WebSocket client (`Peer`) that can also send what a
well-behaved client never would.

Helpers are handed out by fixtures (`wire`), since test modules do not import each other.
"""

from __future__ import annotations

import asyncio
import contextlib
import time
from collections.abc import Awaitable, Callable, Coroutine, Iterator
from types import SimpleNamespace
from typing import Any, ClassVar, TypeVar

import httpx
import msgpack
import numpy as np
import pytest
import websockets
from websockets.asyncio.client import ClientConnection, connect

from pliant.server.app import BackgroundServer
from pliant.server.config import ServerConfig
from pliant.server.room import Room
from pliant.shared.avatar import AvatarModel
from pliant.shared.errors import ProtocolError
from pliant.shared.protocol import (
    Bye,
    Hello,
    Message,
    Refuse,
    SnapshotHistory,
    UpstreamHistory,
    Welcome,
    decode,
    encode,
    rice,
)

ADMIN_KEY = "admin-key-for-tests"
T = TypeVar("T")


def run(coro: Coroutine[Any, Any, T], timeout: float = 30.0) -> T:
    """Run a test's scenario on a fresh event loop, with an overall deadline; the Peers it
    opened are closed afterwards."""

    async def bounded() -> T:
        try:
            async with asyncio.timeout(timeout):
                return await coro
        finally:
            for peer in Peer.opened:
                await peer.close()
            Peer.opened.clear()

    return asyncio.run(bounded())


async def until(
    predicate: Callable[[], bool | Awaitable[bool]], timeout: float = 5.0, what: str = "it"
) -> None:
    """Poll `predicate` until it holds; fail after `timeout` seconds."""
    deadline = time.monotonic() + timeout
    while True:
        result = predicate()
        if not isinstance(result, bool):
            result = await result
        if result:
            return
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout} s waiting for {what}")
        await asyncio.sleep(0.005)


def on_tick(room: Room, fn: Callable[[Any], T]) -> Awaitable[T]:
    """`fn(sim)` on the room's physics thread, between two ticks."""
    return asyncio.wrap_future(room.call(fn))


class Peer:
    """One WebSocket connection to /ws/{room} that speaks frames.

    Everything received is decoded (snapshots against this connection's own history) and
    queued: messages, `ProtocolError`s for frames that do not decode, strings for text
    frames. `send` takes a message (encoded like a client would) or raw bytes or text."""

    opened: ClassVar[list[Peer]] = []  # closed by `run` when the scenario ends

    def __init__(self, ws: ClientConnection) -> None:
        self.ws = ws
        self.inbox: asyncio.Queue[Any] = asyncio.Queue()
        self.seen: list[Any] = []  # everything taken from the inbox, in order
        self.snapshots = SnapshotHistory()
        self.upstream = UpstreamHistory()
        self.welcome: Welcome | None = None
        self._reader = asyncio.create_task(self._read())
        Peer.opened.append(self)

    @classmethod
    async def open(cls, url: str) -> Peer:
        return cls(await connect(url, max_size=2**24, open_timeout=10, ping_interval=None))

    async def _read(self) -> None:
        with contextlib.suppress(websockets.ConnectionClosed):
            async for frame in self.ws:
                if isinstance(frame, str):
                    self.inbox.put_nowait(frame)
                    continue
                try:
                    self.inbox.put_nowait(decode(frame, snapshots=self.snapshots))
                except ProtocolError as e:
                    self.inbox.put_nowait(e)

    async def send(self, item: Message | bytes | str) -> None:
        if isinstance(item, bytes | str):
            await self.ws.send(item)
        else:
            await self.ws.send(encode(item, upstream=self.upstream))

    async def next(self, *kinds: type, timeout: float = 5.0) -> Any:
        """The next received item of one of `kinds` (others are passed over)."""
        async with asyncio.timeout(timeout):
            while True:
                item = await self.inbox.get()
                self.seen.append(item)
                if not kinds or isinstance(item, kinds):
                    return item

    def drain(self) -> list[Any]:
        """Everything received and not yet taken."""
        out = []
        while not self.inbox.empty():
            out.append(self.inbox.get_nowait())
        self.seen += out
        return out

    async def join(self, hello: Hello, timeout: float = 10.0) -> Welcome:
        await self.send(hello)
        reply = await self.next(Welcome, Refuse, timeout=timeout)
        if isinstance(reply, Refuse):
            raise AssertionError(f"refused: {reply.code}: {reply.message}")
        self.welcome = reply
        return reply

    async def closed(self, timeout: float = 5.0) -> int | None:
        """Wait until the server has closed the connection -> its close code."""
        async with asyncio.timeout(timeout):
            await self._reader
            await self.ws.wait_closed()
        return self.ws.close_code

    async def leave(self) -> None:
        """Say Bye (the avatar leaves at once) and close."""
        with contextlib.suppress(websockets.ConnectionClosed):
            await self.send(Bye("done"))
        await self.close()

    def abort(self) -> None:
        """Drop the TCP connection without a closing handshake (a crash, a lost network)."""
        transport = self.ws.transport
        assert transport is not None
        transport.abort()

    async def close(self) -> None:
        with contextlib.suppress(Exception):
            await self.ws.close()
        self._reader.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await self._reader


def upstream_frame(
    first_step: int,
    targets: Any,
    k_stiff: Any,
    torques: Any = None,
    /,
    *,
    bits: tuple[int, int, int, int] = (11, 4, 7, 8),
    **fields: Any,
) -> bytes:
    """An Upstream frame built by hand: order-0 key batch, any values (also ones the
    Upstream constructor would refuse). `bits` are (target, torque, velocity, stiffness);
    `fields` replace or add map entries (None removes one)."""

    def block(x: Any, b: int) -> bytes:
        q = np.floor(np.asarray(x, dtype=np.float64) * float(1 << b) + 0.5).astype(np.int64)
        return rice.encode(rice.zigzag(q.ravel()), [q.size])

    targets = np.atleast_2d(np.asarray(targets, dtype=np.float64))
    n, nq = targets.shape
    wire: dict[str, Any] = {
        "t": "Upstream",
        "v": 3,
        "first_step": first_step,
        "n": n,
        "nq": nq,
        "nv": 0 if torques is None else np.asarray(torques).shape[1],
        "encoding": [0, bits[0], bits[1], bits[2], bits[3]],
        "delta": False,
        "targets": block(targets, bits[0]),
        "k_stiff": block(np.asarray(k_stiff, dtype=np.float64).reshape(n, 1), bits[3]),
    }
    if torques is not None:
        wire["torques"] = block(torques, bits[1])
    for key, value in fields.items():
        if value is None:
            wire.pop(key, None)
        else:
            wire[key] = value
    frame: bytes = msgpack.packb(wire, use_bin_type=True)
    return frame


def rice_block(values: Any) -> bytes:
    """One Rice block of one group holding these signed integers (zigzagged)."""
    q = np.asarray(values, dtype=np.int64).ravel()
    return rice.encode(rice.zigzag(q), [q.size])


def metric(text: str, name: str, room: str | None = None) -> float:
    """One sample of a Prometheus text page (`room` selects the label)."""
    label = "" if room is None else f'{{room="{room}"}}'
    for line in text.splitlines():
        if line.startswith(f"{name}{label} "):
            return float(line.rsplit(" ", 1)[1])
    raise AssertionError(f"no sample {name}{label} in /metrics")


@pytest.fixture(scope="module")
def server() -> Iterator[BackgroundServer]:
    """The service on 127.0.0.1 (an ephemeral port), its admin key from the environment."""
    cfg = ServerConfig.load(environ={"PLIANT_ADMIN_KEY": ADMIN_KEY}, rooms=())
    with BackgroundServer(cfg) as bg:
        yield bg


@pytest.fixture(scope="module")
def http(server: BackgroundServer) -> Iterator[httpx.Client]:
    with httpx.Client(base_url=server.url, timeout=10.0) as client:
        yield client


@pytest.fixture(scope="module")
def admin() -> dict[str, str]:
    return {"X-Admin-Key": ADMIN_KEY}


@pytest.fixture
def new_room(
    server: BackgroundServer, http: httpx.Client, admin: dict[str, str]
) -> Iterator[Callable[..., Room]]:
    """Make rooms through POST /rooms (deleted after the test): new_room(name, **config)."""
    made: list[str] = []

    def make(name: str, scene: str = "empty", **config: Any) -> Room:
        r = http.post(
            "/rooms", json={"name": name, "scene": scene, "config": config}, headers=admin
        )
        assert r.status_code == 201, r.text
        made.append(name)
        return server.server.hubs[name].room

    yield make
    for name in made:
        if name in server.server.hubs:
            http.delete(f"/rooms/{name}", headers=admin)


@pytest.fixture(scope="session")
def hello(avatar: AvatarModel) -> Callable[..., Hello]:
    """hello(name, **fields): a Hello carrying the test avatar's description."""
    description = avatar.description.to_dict()

    def make(name: str = "ada", **fields: Any) -> Hello:
        if fields.get("mode") != "spectator" and "avatar_hash" not in fields:
            fields.setdefault("avatar", description)
        return Hello(name, **fields)

    return make


def break_physics(room: Room, message: str = "the simulation broke") -> None:
    """Make the room's next step raise RuntimeError(message), and wait until its physics
    thread has stopped."""

    def broken_step(n: int = 1) -> None:
        raise RuntimeError(message)

    room.call(lambda sim: setattr(sim, "step", broken_step)).result(timeout=5)

    async def dead() -> None:
        await until(lambda: not room.running, what="the physics thread to stop")

    run(dead())


@pytest.fixture(scope="session")
def wire() -> SimpleNamespace:
    """The helpers: run, until, on_tick, Peer, upstream_frame, metric, break_physics."""
    return SimpleNamespace(
        run=run,
        until=until,
        on_tick=on_tick,
        Peer=Peer,
        upstream_frame=upstream_frame,
        rice_block=rice_block,
        metric=metric,
        break_physics=break_physics,
    )
