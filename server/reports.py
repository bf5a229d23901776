"""What an operator reads about a room's trouble: resets by player and reason, and failures.

Both run on the asyncio side (the broadcast loop) and log sparingly: the first time
something happens in full, then a summary at most every `every_s` seconds while it goes
on, so that a hostile client cannot fill the log (one reset a tick is 500 a second).
Counters go to the room's metrics (`pliant_avatar_resets_by_reason_total`,
`pliant_room_failures_total`).
"""

from __future__ import annotations

import logging
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from pliant.server.room import Room

log = logging.getLogger("pliant.server")

SUMMARY_EVERY_S = 60.0  # [s] between two log lines about the same ongoing trouble


@dataclass
class ResetReport:
    """Reads the simulation's resets by (player, reason) and logs who was reset and why.

    Attributes:
        every_s: [s] the least time between two summaries of one player and reason.
        seen: (player id, reason) -> resets already accounted for.
        logged: (player id, reason) -> [clock s] when it was last logged, and the
            resets not yet logged.
    """

    every_s: float = SUMMARY_EVERY_S
    seen: dict[tuple[int, str], int] = field(default_factory=dict)
    logged: dict[tuple[int, str], tuple[float, int]] = field(default_factory=dict)

    def report(self, room: Room, now: float) -> None:
        """Account for the resets since the last call (now: the server's clock [s])."""
        counts = dict(room.sim.reset_reasons)  # a copy: the physics thread adds to it
        players = dict(room.players)
        added: dict[str, int] = {}
        for key, n in counts.items():
            new = n - self.seen.get(key, 0)
            if new <= 0:
                continue
            self.seen[key] = n
            added[key[1]] = added.get(key[1], 0) + new
            self._log(room, key, new, now, players)
        if added:
            with room.metrics.lock:
                for reason, n in added.items():
                    room.metrics.reset_reasons[reason] = (
                        room.metrics.reset_reasons.get(reason, 0) + n
                    )
        for key in [k for k in self.seen if k[0] not in players]:  # they left: forget them
            self.seen.pop(key, None)
            self.logged.pop(key, None)
            room.sim.reset_reasons.pop(key, None)

    def _log(
        self, room: Room, key: tuple[int, str], new: int, now: float, players: Mapping[int, object]
    ) -> None:
        pid, reason = key
        p = players.get(pid)
        name = getattr(p, "name", "?")
        last = self.logged.get(key)
        if last is None:
            log.warning(
                "room %r: the avatar of player %d (%r) was reset: %s", room.name, pid, name, reason
            )
            self.logged[key] = (now, new - 1)
            return
        when, pending = last
        pending += new
        if now - when >= self.every_s:
            log.warning(
                "room %r: the avatar of player %d (%r) was reset %d more times in %.0f s: %s",
                room.name,
                pid,
                name,
                pending,
                now - when,
                reason,
            )
            self.logged[key] = (now, 0)
        else:
            self.logged[key] = (when, pending)


@dataclass
class FailureLog:
    """Failures of a room's broadcast loop: each counted, each kind logged with its
    traceback once, then summarised at most every `every_s` seconds."""

    every_s: float = SUMMARY_EVERY_S
    _last: dict[str, tuple[float, int]] = field(default_factory=dict)

    def failed(self, room: Room, what: str, now: float) -> None:
        """Call from an `except` block: `what` failed (a kind, without varying numbers)."""
        with room.metrics.lock:
            room.metrics.failures += 1
        last = self._last.get(what)
        if last is None:
            log.exception("room %r: %s failed (logged once; counted in /metrics)", room.name, what)
            self._last[what] = (now, 0)
            return
        when, more = last
        if now - when >= self.every_s:
            log.error(
                "room %r: %s failed %d more times in %.0f s", room.name, what, more + 1, now - when
            )
            self._last[what] = (now, 0)
        else:
            self._last[what] = (when, more + 1)
