"""The lingering close (server/linger.py) on real sockets: a peer that keeps sending after
the close still reads what was written before it, and the socket closes in time."""

from __future__ import annotations

import asyncio
import socket
import struct

from pliant.server.linger import Discard, linger

PORT = 8390  # this area's port range (8300-8399)


class _Inner(asyncio.Protocol):
    def __init__(self) -> None:
        self.lost = asyncio.Event()
        self.transport: asyncio.Transport | None = None

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        assert isinstance(transport, asyncio.Transport)
        self.transport = transport

    def connection_lost(self, exc: Exception | None) -> None:
        self.lost.set()


def test_a_peer_still_sending_reads_what_came_before_the_close() -> None:
    async def scenario() -> tuple[bytes, int]:
        loop = asyncio.get_running_loop()
        a, b = socket.socketpair()
        b.setblocking(False)
        inner = _Inner()
        transport, _ = await loop.connect_accepted_socket(lambda: inner, a)
        assert inner.transport is transport
        transport.pause_reading()  # a cut connection is not read while its Bye goes out
        transport.write(b"bye")  # what the server said last (its Bye, its close frame)
        flood = b"x" * 65536
        with_room = 0
        while True:  # the peer floods and reads nothing: until the server's socket is full
            try:
                await asyncio.wait_for(loop.sock_sendall(b, flood), 0.5)
                with_room += 1
            except TimeoutError:
                break
        discard = linger(transport, linger_s=30.0)
        assert isinstance(discard, Discard)
        for _ in range(16):  # its sends go through again: what arrives is read and dropped
            await asyncio.wait_for(loop.sock_sendall(b, flood), 10.0)
        got = b""
        while not got.endswith(b"bye"):  # the peer reads what came before the close
            got += await asyncio.wait_for(loop.sock_recv(b, 1024), 10.0)
        assert await asyncio.wait_for(loop.sock_recv(b, 1024), 10.0) == b""  # then our FIN
        b.close()  # the peer closes its side: the socket closes long before linger_s
        await asyncio.wait_for(inner.lost.wait(), 10.0)
        assert with_room >= 1
        return got, discard.discarded

    got, discarded = asyncio.run(scenario())
    assert got == b"bye"
    assert discarded >= 16 * 65536  # the flood was read (and nothing parsed)


def test_a_peer_gone_already_is_closed_at_once() -> None:
    # a TCP peer that reset the connection while the server was not reading: half-closing
    # it fails (ENOTCONN), which closes it instead of raising out of the session's close
    async def scenario() -> bool:
        loop = asyncio.get_running_loop()
        with socket.create_server(("127.0.0.1", PORT)) as listener:
            b = socket.create_connection(("127.0.0.1", PORT))
            a, _ = listener.accept()
        inner = _Inner()
        transport, _ = await loop.connect_accepted_socket(lambda: inner, a)
        transport.pause_reading()
        b.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 0))
        b.close()  # a reset
        while True:  # the reset has arrived once the socket says so
            err = a.getsockopt(socket.SOL_SOCKET, socket.SO_ERROR)
            if err or a.getsockopt(socket.IPPROTO_TCP, socket.TCP_INFO, 1)[0] == 7:
                break
            await asyncio.sleep(0.01)
        linger(transport, linger_s=30.0)  # no OSError out of it
        await asyncio.wait_for(inner.lost.wait(), 10.0)
        return transport.is_closing()

    assert asyncio.run(scenario())
