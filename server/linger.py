"""A lingering close: after a policy close frame, read and discard, then close the socket.

A connection cut for its conduct (a flood, a reader that does not keep up) is sent its
Bye and the close frame, and then must cost the event loop nothing more. uvicorn would
read on after its close frame until the peer answers it (up to 10 s), parsing and
discarding every frame: a flooder that never answers would cost the loop that long. Not
reading at all is no better: the peer's unread frames fill the server's socket, and
closing a socket with unread data sends a reset, on which the peer's kernel drops what it
had not yet read, the Bye and the close frame among them (a flooder blocked in its own
send reads nothing until its send returns).

So the transport's protocol is swapped for `Discard`: what arrives is dropped as raw
bytes (a `recv` per chunk, no parsing), which keeps the peer's sends flowing so that it
gets to read; the server's side is half-closed (FIN after the Bye and the close frame);
and the socket closes once the peer closes its side, or after `linger_s` at the most.
"""

from __future__ import annotations

import asyncio

#: [s] the most a cut connection is read and discarded before its socket is closed
LINGER_S = 2.0


class Discard(asyncio.Protocol):
    """Takes over a transport from `inner` (uvicorn's protocol): discards what arrives,
    passes the end of the connection on to `inner`, so that it cleans up as usual."""

    def __init__(self, inner: asyncio.BaseProtocol) -> None:
        self.inner = inner
        self.discarded = 0  # bytes

    def data_received(self, data: bytes) -> None:
        self.discarded += len(data)

    def eof_received(self) -> bool:
        return False  # the peer closed its side: the transport closes

    def pause_writing(self) -> None:
        self.inner.pause_writing()

    def resume_writing(self) -> None:
        self.inner.resume_writing()

    def connection_lost(self, exc: Exception | None) -> None:
        self.inner.connection_lost(exc)


def linger(transport: asyncio.Transport, linger_s: float = LINGER_S) -> Discard | None:
    """Discard what `transport` receives from now on, half-close it once what was written
    is out, and close it after `linger_s` [s] if the peer has not closed by then. -> the
    protocol that took over (None if the transport was closing already)."""
    if transport.is_closing():
        return None
    discard = Discard(transport.get_protocol())
    transport.set_protocol(discard)
    transport.resume_reading()
    try:
        if transport.can_write_eof():
            transport.write_eof()  # sent after the buffered Bye and close frame
    except OSError:  # the peer is gone already (ENOTCONN): nothing to linger for
        transport.close()
        return discard
    asyncio.get_running_loop().call_later(linger_s, transport.close)
    return discard
