"""The client's network shell: a websocket moving bytes in and out of a ClientConnection."""

from __future__ import annotations

import asyncio
import contextlib
import fcntl
import socket
import struct
import termios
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
    Upstream,
    Welcome,
)

#: [s] of reading frames in a row, at most, before the link lets the rest of the loop run
#: (a time, not a count of frames: what a frame costs to decode depends on its size).
READ_SLICE_S = 0.004

#: [bytes] the kernel's send buffer of the link's socket (fixed: auto-tuned, it grew to
#: about a megabyte a bot, 30 s of batches, when the server read too slowly at 16 players)
SEND_BUFFER_BYTES = 8 * 1024
#: [bytes] the transport's own buffer before a send waits (websockets' `write_limit`;
#: 32 KiB by default). An Upstream batch is not even written while it holds anything
#: (`Link.congested`): it is skipped, and the next one that goes is the newest.
WRITE_LIMIT_BYTES = 8 * 1024
#: [bytes] the link is congested while the kernel holds more than this not yet taken by
#: the peer (TIOCOUTQ): the send buffer's limit alone let a segment on loopback (MTU 64
#: KiB, where the kernel appends to the last segment without checking it) hold 33 kB,
#: 0.8 s of a bot's batches
UNSENT_BYTES = 4 * 1024


def _unsent(fd: int) -> int:
    """[bytes] in the socket's kernel send queue (TIOCOUTQ; 0 where the OS has no such
    call: the send buffer's limit alone then bounds it)."""
    try:
        out: int = struct.unpack("i", fcntl.ioctl(fd, termios.TIOCOUTQ, b"\0\0\0\0"))[0]
    except (OSError, AttributeError):
        return 0
    return out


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
        self.skipped_batches = 0  # Upstream batches not sent: the socket took no more
        self._fd = -1  # the socket's descriptor, for its kernel queue (`congested`)
        self._reader: asyncio.Task[None] | None = None
        self.closed = asyncio.Event()

    async def connect(self, hello: Hello, timeout: float = 30.0) -> Welcome:
        try:
            self.ws = await websockets.connect(  # no permessage-deflate: `pliant bench codec`
                self.url,
                max_size=2**20,
                open_timeout=timeout,
                compression=None,
                write_limit=WRITE_LIMIT_BYTES,
            )
        except (OSError, websockets.InvalidURI, websockets.InvalidHandshake) as e:
            raise ServerGone(f"cannot reach {self.url}: {e}") from None
        sock = self.ws.transport.get_extra_info("socket")
        if sock is not None:
            with contextlib.suppress(OSError):
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, SEND_BUFFER_BYTES)
            self._fd = sock.fileno()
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

    def congested(self) -> bool:
        """Whether the socket holds bytes the kernel has not taken: its send buffer
        (SEND_BUFFER_BYTES) is full, the server reads slower than this link sends."""
        if self.ws is None:
            return False
        if self.ws.transport.get_write_buffer_size() > 0:
            return True
        return self._fd >= 0 and _unsent(self._fd) > UNSENT_BYTES

    async def send(self, msg: Message) -> None:
        """Send a message; ServerGone once the connection is closed. An Upstream batch
        is skipped (not encoded, counted in `skipped_batches`) while the link is
        `congested`: the server gets the newest batch late, not a queue of old ones, and
        the next batch sent is key-coded (the stream has a hole: no delta across it)."""
        if self.conn.state is State.CLOSED or self.closed.is_set():
            raise ServerGone(f"the connection to {self.url} is closed: {self.conn.close_reason}")
        if isinstance(msg, Upstream) and self.conn.state is State.OPEN and self.congested():
            self.skipped_batches += 1
            self.conn.upstream.reset()  # its steps never reach the server: the next is a key
            return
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
