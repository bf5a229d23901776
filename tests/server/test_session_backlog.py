"""Overload upstream, over real websockets: a server that cannot read a player's socket for
a while (its reader held back, as a busy event loop holds it at 16 players) gets that
player's newest batch late when it reads again, not a queue of the old ones.

The session's reader is held through `Session.reading` while a real replaying bot (its own
`Link`, the real socket buffers of both ends) plays on. What piled up meanwhile, in the
kernel's buffers of both ends and uvicorn's, is what the bot wrote and the server did not
read: bounded by the buffers (`receive_buffer_bytes`, client/net.py's SEND_BUFFER_BYTES),
not by the time held. The bot skips what its socket does not take (`skipped_steps`)
and goes on with a key batch; once the reader runs again, a batch sent after that moment
drives the avatar (the snapshots' echo names it) within a bounded number of batches.
"""

from __future__ import annotations

import asyncio
import fcntl
import struct
import termios
import time
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest

from pliant.client.net import Link
from pliant.client.replay import ReplayBot, UpstreamStream, record_stream
from pliant.server.app import BackgroundServer
from pliant.server.config import ServerConfig
from pliant.server.session import Session, receive_buffer_bytes
from pliant.shared.avatar import AvatarDescription
from pliant.shared.protocol import Bye, Error, Hello, Snapshot, Upstream

ROOM = "lobby"
#: the hold ends once the bot has skipped this many batches (its socket is full) ...
HOLD_SKIPS = 25
#: ... or has written this many batches into its socket (5 s of them: on main the
#: buffers auto-tune and take them all)
HOLD_BATCHES = 250
#: [bytes] at most piled up in all buffers between the bot and the session: the server's
#: kernel receive buffer, the client's send buffer and the one read uvicorn takes from
#: it, with the kernel's own accounting (it doubles what it is given)
PILED_BOUND = 64 * 1024
#: batches the bot sends after the reader runs again before one of them shows in its avatar
#: (the room plays the backlog's records, then the jitter buffer's lag; 2.4 s of batches,
#: for a room that runs below real time on a loaded machine: the 5 s of a queue take more)
FRESH_WITHIN = 120


@pytest.fixture(scope="module")
def stream() -> UpstreamStream:
    return record_stream("clip:punch", seconds=2.0)


@pytest.fixture(scope="module")
def served() -> Iterator[BackgroundServer]:
    with BackgroundServer(ServerConfig(rooms=((ROOM, "empty"),))) as bg:
        yield bg


def _queued(sock: Any, request: int) -> int:
    """Bytes in a socket's kernel queue: FIONREAD (unread), TIOCOUTQ (unsent)."""
    out: int = struct.unpack("i", fcntl.ioctl(sock.fileno(), request, b"\0" * 4))[0]
    return out


async def _until(condition: Any, playing: asyncio.Task[Any]) -> None:
    """Wait for a condition that the bot's own events make true (it sends, it reads)."""
    while not condition():
        assert not playing.done(), playing.result().errors
        await asyncio.sleep(0.01)


def test_a_held_back_reader_gets_the_newest_batch_late_not_a_queue(
    served: BackgroundServer, stream: UpstreamStream
) -> None:
    hub = served.server.hubs[ROOM]
    loop = hub.task.get_loop()

    async def scenario() -> dict[str, Any]:
        bot = ReplayBot(served.ws_url(ROOM), stream, "held")
        playing = asyncio.create_task(bot.run(3600.0))
        await _until(lambda: bot.stats.latencies, playing)  # joined, and its steps show
        session: Session = next(
            s for s in list(hub.sessions) if s.player and s.player.player_id == bot.stats.player_id
        )
        link = bot.link
        assert link is not None
        loop.call_soon_threadsafe(session.reading.clear)
        await asyncio.sleep(0.1)  # what the reader had in hand goes through first
        batches0, bytes0 = bot.stats.batches, link.bytes_out
        skips0 = bot.stats.skipped_steps
        await _until(
            lambda: (
                bot.stats.skipped_steps - skips0 >= HOLD_SKIPS * bot.batch
                or bot.stats.batches - batches0 >= HOLD_BATCHES
            ),
            playing,
        )
        server_sock = session._transport.get_extra_info("socket") if session._transport else None
        unread = _queued(server_sock, termios.FIONREAD) if server_sock is not None else -1
        unsent = _queued(link.ws.transport.get_extra_info("socket"), termios.TIOCOUTQ)
        seen = {
            "sent_while_held": bot.stats.batches - batches0,
            "piled_bytes": link.bytes_out - bytes0,
            "server_unread": unread,
            "client_unsent": unsent,
            "skipped": (bot.stats.skipped_steps - skips0) // bot.batch,
        }
        resumed_at, batches1 = time.monotonic(), bot.stats.batches
        loop.call_soon_threadsafe(session.reading.set)
        # a snapshot whose echo names a batch the bot sent after the reader ran again
        await _until(lambda: any(t - lat >= resumed_at for t, lat in bot.stats.latencies), playing)
        seen["sent_until_fresh"] = bot.stats.batches - batches1
        seen["errors"] = list(bot.stats.errors)
        bot.stop()
        await playing
        return seen

    seen = asyncio.run(asyncio.wait_for(scenario(), 120.0))
    # the buffers took a bounded amount and then the bot skipped: no queue of old batches
    assert seen["piled_bytes"] <= PILED_BOUND, seen
    assert seen["skipped"] >= HOLD_SKIPS, seen
    # the kernel doubles the size it is given (its bookkeeping) and admits one segment over
    assert seen["server_unread"] <= 2 * receive_buffer_bytes(served.server.limits) + 8192, seen
    # the avatar is driven by fresh records soon after: the backlog is short
    assert seen["sent_until_fresh"] <= FRESH_WITHIN, seen
    assert seen["errors"] == [], seen  # no rate limit, no gap notice: a key batch mended it


def test_a_performers_link_skips_the_batches_its_socket_cannot_take_and_resumes_with_a_key(
    served: BackgroundServer, stream: UpstreamStream
) -> None:
    # client/player.py sends through Link.send: an Upstream it encodes itself, delta-coded
    # against the batch before. While the socket is full the batch is skipped, not
    # queued; the next one sent starts a key batch, which the server decodes (a delta
    # across the hole would not continue what the server holds: a gap Error).
    hub = served.server.hubs[ROOM]
    loop = hub.task.get_loop()
    n = 10

    def batch(k: int) -> Upstream:
        rows = slice((k * n) % stream.length, (k * n) % stream.length + n)
        if rows.stop > stream.length:
            rows = slice(0, n)
        return Upstream(
            k * n,
            stream.targets[rows],
            np.ones(n),
            torques=stream.torques[rows],
            target_velocities=stream.target_velocities[rows],
        )

    async def scenario() -> dict[str, Any]:
        link = Link(served.ws_url(ROOM))
        welcome = await link.connect(Hello("performer", avatar=AvatarDescription().to_dict()))
        errors: list[str] = []
        echoes: list[int] = []

        async def read() -> None:
            while True:
                msg = await link.inbox.get()
                if isinstance(msg, Error):
                    errors.append(msg.code)
                elif isinstance(msg, Snapshot) and msg.echo is not None:
                    echoes.append(msg.echo)

        reader = asyncio.create_task(read())
        k = 0
        t0 = time.monotonic()

        async def send_until(done: Any) -> None:
            # the performer's own schedule: batch k is due at t0 + k n h (a client that
            # falls behind its step clock has its records dropped beyond the jitter
            # buffer's lag cap, as it should)
            nonlocal k
            while not done():
                await link.send(batch(k))
                k += 1
                await asyncio.sleep(max(0.0, t0 + k * n * welcome.timestep - time.monotonic()))

        try:
            await send_until(lambda: bool(echoes))  # playing: its steps show
            session: Session = next(
                s
                for s in list(hub.sessions)
                if s.player and s.player.player_id == welcome.player_id
            )
            loop.call_soon_threadsafe(session.reading.clear)
            sent0, bytes0 = k, link.bytes_out
            await send_until(
                lambda: link.skipped_batches >= HOLD_SKIPS or k - sent0 >= HOLD_BATCHES
            )
            seen: dict[str, Any] = {
                "piled_bytes": link.bytes_out - bytes0,
                "skipped": link.skipped_batches,
            }
            resumed_step = k * n
            loop.call_soon_threadsafe(session.reading.set)
            k1 = k
            await send_until(lambda: bool(echoes) and echoes[-1] >= resumed_step)
            seen["sent_until_fresh"] = k - k1
            seen["errors"] = errors
            await link.send(Bye("done"))
        finally:
            reader.cancel()
            await link.close()
        return seen

    seen = asyncio.run(asyncio.wait_for(scenario(), 120.0))
    assert seen["piled_bytes"] <= PILED_BOUND, seen
    assert seen["skipped"] >= HOLD_SKIPS, seen
    assert seen["sent_until_fresh"] <= FRESH_WITHIN, seen
    assert seen["errors"] == [], seen  # the key batch after the hole decoded: no gap Error
