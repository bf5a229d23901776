"""Reading ahead of a busy session: a disconnect is noticed, frames are kept in order."""

from __future__ import annotations

import asyncio

from pliant.server.liveness import Liveness


def test_a_disconnect_during_the_watch_marks_the_peer_gone_and_nothing_is_lost() -> None:
    async def scenario() -> None:
        events: asyncio.Queue[dict[str, object]] = asyncio.Queue()
        live = Liveness(events.get)
        async with live.watching():
            assert live.alive()
            events.put_nowait({"type": "websocket.receive", "bytes": b"ping"})
            events.put_nowait({"type": "websocket.disconnect", "code": 1000})
            for _ in range(5):
                await asyncio.sleep(0)
            assert not live.alive()
        assert (await live.receive())["bytes"] == b"ping"  # then the disconnect, in order
        assert (await live.receive())["type"] == "websocket.disconnect"

    asyncio.run(scenario())


def test_a_watch_that_ends_first_leaves_the_socket_to_the_session() -> None:
    async def scenario() -> None:
        events: asyncio.Queue[dict[str, object]] = asyncio.Queue()
        live = Liveness(events.get)
        async with live.watching():
            pass
        events.put_nowait({"type": "websocket.receive", "bytes": b"after"})
        assert live.alive()
        assert (await live.receive())["bytes"] == b"after"  # read by the session itself
        assert events.empty()

    asyncio.run(scenario())


def test_a_disconnect_already_queued_is_seen_before_the_body_runs() -> None:
    async def scenario() -> None:
        events: asyncio.Queue[dict[str, object]] = asyncio.Queue()
        events.put_nowait({"type": "websocket.disconnect", "code": 1000})
        live = Liveness(events.get)
        async with live.watching():
            assert not live.alive()

    asyncio.run(scenario())
