"""A room and the connections watching it, and the room-wide Bye from any thread."""

from __future__ import annotations

import asyncio
import contextlib
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

from pliant.server.reports import FailureLog, ResetReport
from pliant.server.room import Room
from pliant.shared.protocol import Snapshot

if TYPE_CHECKING:
    from pliant.server.session import Session


@dataclass
class Hub:
    """A room and the connections watching it.

    claims: join token -> the connection holding it (a token admits one at a time);
    player_tokens: player id -> the token its player joined with (a resume must show it).
    """

    room: Room
    sessions: set[Session] = field(default_factory=set)
    snapshots: asyncio.Queue[Snapshot] = field(default_factory=lambda: asyncio.Queue(maxsize=8))
    task: asyncio.Task[None] | None = None
    closing: set[asyncio.Future[None]] = field(default_factory=set)  # Byes under way
    claims: dict[str, Session] = field(default_factory=dict)
    player_tokens: dict[int, str | None] = field(default_factory=dict)
    resets: ResetReport = field(default_factory=ResetReport)
    failures: FailureLog = field(default_factory=FailureLog)


def say_bye(loop: asyncio.AbstractEventLoop, hub: Hub, reason: str) -> None:
    """From any thread: Bye to every connection of the hub (its room has closed)."""

    def bye() -> None:
        for s in list(hub.sessions):
            hub.closing.add(task := asyncio.ensure_future(s.close(reason)))
            task.add_done_callback(hub.closing.discard)

    with contextlib.suppress(RuntimeError):  # the loop is closing
        loop.call_soon_threadsafe(bye)
