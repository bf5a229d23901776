"""Whether a WebSocket's peer is still there while its session is busy with a join.

ASGI tells an application that its peer left only through `receive()`, and a
session does not read while it awaits a join (tens of milliseconds to seconds
in a busy room). `Liveness.watching()` reads ahead meanwhile: a disconnect
marks the peer gone (`alive()` turns false, and the room drops the join
before it costs anything); frames read ahead are held, in order, for the
session's next `receive()`, so nothing is lost or reordered.
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
from collections.abc import AsyncIterator, Awaitable, Callable, MutableMapping
from typing import Any

Message = MutableMapping[str, Any]

#: Frames held at most while a join is under way; past it the watch stops reading
#: (a client that sends more before its Welcome gets them read after the join).
MAX_HELD = 64


class Liveness:
    """Reads ahead of a session on `receive` (an ASGI receive) while it is busy."""

    def __init__(self, receive: Callable[[], Awaitable[Message]]) -> None:
        self._receive = receive
        self._held: collections.deque[Message] = collections.deque()
        self._gone = False

    def alive(self) -> bool:
        """False once the peer is known to have disconnected."""
        return not self._gone

    async def receive(self) -> Message:
        """The next ASGI event: one read ahead first, else the socket's next."""
        if self._held:
            return self._held.popleft()
        return await self._receive()

    async def _read_ahead(self) -> None:
        while len(self._held) < MAX_HELD:
            message = await self._receive()
            self._held.append(message)
            if message.get("type") == "websocket.disconnect":
                self._gone = True
                return

    @contextlib.asynccontextmanager
    async def watching(self) -> AsyncIterator[None]:
        """Read ahead while the body runs (not if the peer already left)."""
        if self._gone:
            yield
            return
        task = asyncio.create_task(self._read_ahead())
        await asyncio.sleep(0)  # what already arrived (a disconnect) is seen before the body
        try:
            yield
        finally:
            task.cancel()  # a read under way is lost to nobody: an ASGI receive is a queue
            with contextlib.suppress(asyncio.CancelledError):
                await task
