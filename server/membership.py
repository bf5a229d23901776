"""Who is in a room: joins, leaves, drops and resumes (the asyncio side).

A membership change compiles the room's new model on the low-priority
background thread and hands it to the physics thread, which swaps it in at
a tick boundary (`install`, the room's). Changes are serialised: one plan
and swap at a time, so two joins never plan against the same room or take
the same place.

What a join costs, and who pays it: a compile (tens of milliseconds of one
core at 12 avatars, more in a bigger room) that the joins after it wait for.
So a join is turned away before it costs anything when it cannot succeed or
would wait too long:
- a room whose places are all taken or promised to joins under way answers
  `room_full` at once;
- at most `join_queue` joins wait behind the one compiling; one more is
  refused with `room_busy` and a retry hint (about how long the queue takes);
- a join whose connection is gone (`alive()` false: the client sent Hello and
  left) is dropped when its turn comes, before its compile, and again before
  its swap, so ghosts never reach the room.
"""

from __future__ import annotations

import asyncio
import logging
import threading
import time
from collections.abc import Awaitable, Callable
from dataclasses import dataclass
from typing import Any

from pliant.server.config import RoomConfig
from pliant.server.idle import IdleGate
from pliant.server.metrics import RoomMetrics
from pliant.server.player import Player
from pliant.server.simulation import MainSimulation
from pliant.server.threads import in_background
from pliant.shared.avatar import AvatarModel
from pliant.shared.config import Method
from pliant.shared.control.tracker import PliantTracker
from pliant.shared.errors import PliantError
from pliant.shared.protocol import ErrorCode, JitterBuffer
from pliant.shared.protocol.messages import Mode, PlayerId
from pliant.shared.room.model import AvatarEntry, Placement, RoomModel

log = logging.getLogger("pliant.room")

#: Joins that may wait behind the one compiling; one more is refused with `room_busy`.
JOIN_QUEUE = 8
#: The retry hint before any join has been timed [s].
FIRST_JOIN_S = 0.2
#: The code of a join dropped because its connection went away (nobody reads it).
GONE = "gone"

#: Installs a planned room on the physics thread: (room, joined ids, left ids).
Install = Callable[[RoomModel, tuple[int, ...], tuple[int, ...]], Awaitable[None]]


def _always() -> bool:
    return True


@dataclass
class _Pending:
    """An admitted join not yet done: its connection's `alive()`, and whether its player
    is already in `players` (then it is counted there, not as a promise)."""

    alive: Callable[[], bool]
    seated: bool = False


class JoinError(PliantError):
    """A join was refused; `code` is the protocol's refusal code."""

    def __init__(self, code: str, message: str):
        super().__init__(message)
        self.code = code


def default_spawns(n: int = 64) -> list[Placement]:
    """Play spaces on a 2 m grid, four to a row, everyone facing +X."""
    return [Placement(2.0 * (k % 4), 2.0 * (k // 4), 0.0) for k in range(n)]


class Membership:
    """A room's players and the changes to its set of avatars.

    Attributes:
        players: by id; guarded by `lock` (read from any thread).
    """

    def __init__(
        self,
        name: str,
        sim: MainSimulation,
        config: RoomConfig,
        spawns: list[Placement],
        metrics: RoomMetrics,
        idle: IdleGate,
        install: Install,
        clock: Callable[[], float],
        join_queue: int = JOIN_QUEUE,
    ) -> None:
        self.name, self.sim, self.config, self.spawns = name, sim, config, spawns
        self.metrics, self.idle, self.install, self.clock = metrics, idle, install, clock
        self.join_queue = join_queue
        self.players: dict[int, Player] = {}
        self.lock = threading.Lock()
        self.changing = 0  # membership changes under way (their ticks count as join ticks)
        self._joining: list[_Pending] = []  # admitted joins, in order
        self._serial: asyncio.Lock | None = None
        self._next_id = 1
        self._join_s = FIRST_JOIN_S  # how long the last join took [s]
        self.closed: str | None = None  # why joins are refused for good (a failed room)

    @property
    def queued(self) -> int:
        """Joins admitted and not yet done (the one compiling and those waiting) whose
        connections are still there: a ghost takes no place in the room or the queue."""
        return sum(j.alive() for j in self._joining)

    @property
    def promised(self) -> int:
        """Places promised to live joins whose players are not yet in `players`: with
        `players`, the places taken (a join under way is counted once, not twice)."""
        return sum(j.alive() for j in self._joining if not j.seated)

    def _serialised(self) -> asyncio.Lock:
        if self._serial is None:
            self._serial = asyncio.Lock()
        return self._serial

    def _count_players(self) -> None:
        with self.metrics.lock:
            self.metrics.players = len(self.players)

    async def _change(self, add: list[AvatarEntry], remove: list[int]) -> RoomModel:
        """Compile the changed room off the tick thread (the caller holds the serial lock)."""
        return await in_background(self.sim.plan, add, remove, self.idle.wait)

    def _free_spawn(self) -> Placement:
        """The first play space no avatar is placed at (the caller holds the serial lock,
        so two joins never take the same one)."""
        used = {(e.placement.x, e.placement.y) for e in self.sim.entries}
        for s in self.spawns:
            if (s.x, s.y) not in used:
                return s
        raise JoinError(ErrorCode.ROOM_FULL, f"room {self.name!r} has no free place")

    def _admit(self) -> None:
        """Refuse at once a join that cannot succeed or would wait too long."""
        if self.closed is not None:
            raise JoinError(ErrorCode.SERVER_ERROR, self.closed)
        with self.lock:
            present = len(self.players)
        cap, promised, joining = self.config.max_players, self.promised, self.queued
        if present + promised >= cap:
            raise JoinError(
                ErrorCode.ROOM_FULL,
                f"room {self.name!r} is full ({cap}: {present} in it, {promised} more joining)",
            )
        if joining > self.join_queue:
            with self.metrics.lock:
                self.metrics.joins_busy += 1
            wait = joining * self._join_s
            raise JoinError(
                ErrorCode.ROOM_BUSY,
                f"room {self.name!r} has {joining} joins under way; retry in {wait:.1f} s",
            )

    async def join(
        self,
        name: str,
        avatar: AvatarModel,
        method: Method,
        mode: Mode,
        alive: Callable[[], bool] = _always,
    ) -> Player:
        """Add a player's avatar to the room (refusals raise JoinError).

        alive: whether the joining connection is still there; a join whose connection
        is gone is dropped (JoinError `gone`) before its compile and before its swap."""
        self._admit()
        pending = _Pending(alive)
        self._joining.append(pending)
        try:
            async with self._serialised():
                if not alive():
                    raise self._gone(name, "before its compile")
                t0 = time.perf_counter()
                player = await self._join(name, avatar, method, mode, pending)
                self._join_s = time.perf_counter() - t0
                return player
        finally:
            self._joining.remove(pending)

    def _gone(self, name: str, when: str) -> JoinError:
        with self.metrics.lock:
            self.metrics.joins_dropped += 1
        log.info(
            "room %r: dropped the join of %r %s: its connection is gone", self.name, name, when
        )
        return JoinError(GONE, "the connection went away")

    async def _join(
        self, name: str, avatar: AvatarModel, method: Method, mode: Mode, pending: _Pending
    ) -> Player:
        alive = pending.alive
        with self.lock:
            pid = self._next_id
        entry = AvatarEntry(pid, avatar, method, self._free_spawn())
        h = self.config.timestep
        tracker = PliantTracker(avatar) if mode == "thin" and method is Method.PLIANT else None
        jitter = JitterBuffer(h, max_lag=self.config.max_lag_s)
        player = Player(PlayerId(pid), name, avatar, method, mode, jitter, tracker=tracker)
        with self.lock:
            self._next_id += 1
            self.players[pid] = player
            pending.seated = True  # counted in `players` from now on
        self._count_players()
        self.changing += 1
        try:
            planned = await self._change([entry], [])
            if not alive():
                raise self._gone(name, "before its swap")
            await self.install(planned, (pid,), ())
        except BaseException:
            with self.lock:
                self.players.pop(pid, None)
            self._count_players()
            raise
        finally:
            self.changing -= 1
        return player

    async def leave(self, player_id: int, generation: int | None = None) -> bool:
        """Remove a player and their avatar. With `generation`, only if the player was not
        taken over by a later connection (a resume) meanwhile. -> whether it was removed."""
        async with self._serialised():
            with self.lock:
                p = self.players.get(player_id)
                if p is None or (generation is not None and p.generation != generation):
                    return False
                del self.players[player_id]
            self._count_players()
            if player_id in self.sim.room.avatars:
                self.changing += 1
                try:
                    await self.install(await self._change([], [player_id]), (), (player_id,))
                finally:
                    self.changing -= 1
            return True

    def disconnected(self, player_id: int, generation: int | None = None) -> None:
        """The connection dropped: hold the avatar for `resume_s`, then it is removed.

        With `generation`, nothing happens if a later connection has taken the player over."""
        with self.lock:
            p = self.players.get(player_id)
            if p is not None and (generation is None or p.generation == generation):
                p.connected = False
                p.disconnected_at = self.clock()

    def resume(self, resume_id: str) -> Player | None:
        """Give a player back to a new connection (`resume_id` from their Welcome).

        A player whose old connection is still thought alive is taken over: its
        `generation` moves on, so the old connection's end no longer touches it."""
        with self.lock:
            for p in self.players.values():
                if p.resume_id == resume_id:
                    p.connected = True
                    p.disconnected_at = None
                    p.generation += 1
                    with p.lock:
                        p.jitter = JitterBuffer(self.config.timestep, max_lag=self.config.max_lag_s)
                    p.placed = False
                    return p
        return None

    async def expire(self) -> list[int]:
        """Remove players whose resume window has passed."""
        now = self.clock()
        with self.lock:
            gone = [
                (p.player_id, p.generation)
                for p in self.players.values()
                if not p.connected
                and p.disconnected_at is not None
                and now - p.disconnected_at >= self.config.resume_s
            ]
        removed: list[int] = []
        for pid, generation in gone:
            with self.lock:
                p = self.players.get(pid)
                still = p is not None and not p.connected and p.generation == generation
            if still and await self.leave(pid, generation):
                removed.append(pid)
        return removed

    def info(self) -> list[dict[str, Any]]:
        """The players as the REST API lists them."""
        with self.lock:
            return [
                {
                    "id": p.player_id,
                    "name": p.name,
                    "method": p.method.value,
                    "mode": p.mode,
                    "connected": p.connected,
                    "playout": None if p.status is None else p.status.value,
                    "jitter": _jitter(p),
                }
                for p in self.players.values()
            ]


def _jitter(p: Player) -> dict[str, Any]:
    """What the player's jitter buffer holds back: its lag against the transit of the
    records [steps], and how long played records waited in it [ms]."""
    with p.lock:
        st = p.jitter.stats()
    return {
        "lag": st.lag,
        "target_lag": st.target_lag,
        "slack": st.slack,
        "jitter": st.jitter,
        "mean_wait_ms": 1e3 * st.mean_wait,
        "wait_ms": {"p50": 1e3 * st.wait_p50, "p99": 1e3 * st.wait_p99},
        "cap": st.cap,
        "last_batch": st.last_batch,  # (first step, arrival [s, the server's monotonic clock])
        "counts": st.counts,
    }
