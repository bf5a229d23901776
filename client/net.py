"""The client's network shell: a websocket moving bytes in and out of a ClientConnection."""

from __future__ import annotations

import asyncio
import contextlib
import time
from collections.abc import Callable
from typing import Any

import websockets

from pliant.shared.errors import PliantError, ProtocolError
from pliant.shared.protocol import (
    ClientConnection,
    Hello,
    Message,
    Refuse,
    State,
    Welcome,
)

#: [s] of reading frames in a row, at most, before the link lets the rest of the loop run
#: (a time, not a count of frames: what a frame costs to decode depends on its size).
READ_SLICE_S = 0.004


class ConnectionRefused(PliantError):
    def __init__(self, code: str, message: str):
        super().__init__(f"the server refused the join: {code}: {message}")
        self.code = code


class ServerGone(PliantError):
    pass


class Link:
    """One connection to /ws/{room}: send messages, receive them through a queue."""

    def __init__(
        self,
        url: str,
        clock: Callable[[], float] = time.monotonic,
        slice_clock: Callable[[], float] = time.perf_counter,
        inbound: Callable[[bytes], bytes] | None = None,
    ) -> None:
        """clock: the protocol's (timestamps, timeouts) [s]; slice_clock: the time spent
        reading, against READ_SLICE_S [s] (a real one: it measures the work of the loop);
        inbound: applied to each received frame before it is decoded (a load bot keeps
        only its own avatar of each Snapshot, `client.replay`)."""
        self.url = url
        self.inbound = inbound
        self.clock = clock
        self.slice_clock = slice_clock
        self.conn = ClientConnection(clock=clock)
        self.ws: Any = None
        self.inbox: asyncio.Queue[Message] = asyncio.Queue()
        self.bytes_in = 0
        self.bytes_out = 0
        self._reader: asyncio.Task[None] | None = None
        self.closed = asyncio.Event()

    async def connect(self, hello: Hello, timeout: float = 30.0) -> Welcome:
        try:
            self.ws = await websockets.connect(  # no permessage-deflate: `pliant bench codec`
                self.url, max_size=2**20, open_timeout=timeout, compression=None
            )
        except (OSError, websockets.InvalidURI, websockets.InvalidHandshake) as e:
            raise ServerGone(f"cannot reach {self.url}: {e}") from None
        self._reader = asyncio.create_task(self._read())
        try:
            await self.send(hello)
            async with asyncio.timeout(timeout):
                while True:
                    msg = await self.inbox.get()
                    if isinstance(msg, Welcome):
                        return msg
                    if isinstance(msg, Refuse):
                        raise ConnectionRefused(msg.code, msg.message)
        except TimeoutError:
            await self.close()
            raise ServerGone(f"no answer to the join from {self.url} in {timeout} s") from None
        except BaseException:  # refused, gone, cancelled: no socket is left open behind
            await self.close()
            raise

    async def send(self, msg: Message) -> None:
        """Send a message; ServerGone once the connection is closed."""
        if self.conn.state is State.CLOSED or self.closed.is_set():
            raise ServerGone(f"the connection to {self.url} is closed: {self.conn.close_reason}")
        try:
            self.conn.send(msg)
        except ProtocolError as e:
            raise ServerGone(f"cannot send on this connection: {e}") from None
        await self._flush()

    async def send_frame(self, frame: bytes) -> None:
        """Send a frame encoded by the caller (a replayed Upstream batch, `client.replay`),
        which keeps its own stream continuous; ServerGone once the connection is closed."""
        if self.conn.state is not State.OPEN or self.closed.is_set():
            raise ServerGone(f"the connection to {self.url} is closed: {self.conn.close_reason}")
        await self._write(frame)

    async def _flush(self) -> None:
        for frame in self.conn.data_to_send():
            await self._write(frame)

    async def _write(self, frame: bytes) -> None:
        """One frame on the socket, counted; ServerGone if the server has closed it."""
        self.bytes_out += len(frame)
        try:
            await self.ws.send(frame)
        except websockets.ConnectionClosed:
            self.closed.set()
            raise ServerGone("the server closed the connection") from None

    async def _read(self) -> None:
        started = self.slice_clock()
        try:
            async for frame in self.ws:
                if isinstance(frame, str):
                    continue
                self.bytes_in += len(frame)
                self.conn.receive_data(frame if self.inbound is None else self.inbound(frame))
                for msg in self.conn.events_received():
                    self.inbox.put_nowait(msg)
                if self.conn.state is State.CLOSED:
                    break
                # A frame already received is handed over without a wait, so a backlog
                # (a busy machine) would be decoded in one go, holding the loop: whatever
                # waits on it (a bot's Bye on SIGTERM) goes in after every READ_SLICE_S
                # of reading (not after every frame: a player behind real time, always
                # ready to step, would then let one snapshot in per batch and read ever
                # further behind).
                if self.slice_clock() - started >= READ_SLICE_S:
                    await asyncio.sleep(0)
                    started = self.slice_clock()
        except websockets.ConnectionClosed:
            pass
        finally:
            self.conn.receive_eof()
            self.closed.set()

    async def close(self) -> None:
        """Close the websocket (a close handshake) and stop reading; safe to call twice."""
        if self._reader is not None:
            self._reader.cancel()
            await asyncio.wait([self._reader])  # its end, whatever it was
        if self.ws is not None:
            with contextlib.suppress(Exception):
                await self.ws.close()
        self.closed.set()
