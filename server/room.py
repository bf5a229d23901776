"""A room: one main simulation, its physics thread, its players.

Threads and ownership:
- the physics thread owns `sim` once started. Its loop is a `Ticker`
  (`pliant.server.ticker`: the pacing, the real-time priority, the sleeps lent
  to the compile thread) whose tick here is: install membership changes and
  run `call` jobs (`before_tick`), apply each player's record and step
  (`pliant.server.records`), a Snapshot every 1/snapshot_rate seconds of
  simulated time (`after_step`), the room's metrics (`after_tick`);
- the asyncio side (app.py) fills jitter buffers (`push`) and asks for joins
  and leaves (`pliant.server.membership`). A join compiles the new model on a
  background thread of the lowest OS priority and hands it to the physics
  thread, which swaps it in at a tick boundary, so ticks never wait for a
  compile;
- anything else that must touch `sim` while the thread runs goes through
  `call`, which runs a function on the physics thread between two ticks.

A physics thread that raises (a bug, a broken simulation) closes the room:
one log line, `physics_failures` in its metrics, `error` set (and /healthz
names it), joins refused with `server_error`; the process and its other
rooms go on.
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import logging
import queue
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, TypeVar

from pliant.server.auth import Tokens
from pliant.server.config import RoomConfig
from pliant.server.idle import IdleGate
from pliant.server.membership import JoinError, Membership, default_spawns
from pliant.server.metrics import RoomMetrics
from pliant.server.player import Player
from pliant.server.records import apply_records, push
from pliant.server.simulation import MainSimulation
from pliant.server.snapshot import build_snapshot
from pliant.server.threads import (
    REALTIME_SLOTS,
    PhysicsPriority,
    RealtimeSlots,
    background_executor,
)
from pliant.server.ticker import Tick, Ticker
from pliant.shared.avatar import AvatarModel
from pliant.shared.config import Method
from pliant.shared.protocol import Snapshot, Upstream
from pliant.shared.protocol.messages import Mode
from pliant.shared.room.geometry import room_geometry
from pliant.shared.room.model import Placement, RoomModel
from pliant.shared.room.scene import Scene

Clock = Callable[[], float]
T = TypeVar("T")

log = logging.getLogger("pliant.room")

__all__ = ["JoinError", "Room", "default_spawns"]


@dataclass(frozen=True)
class _Swap:
    room: RoomModel
    joined: tuple[int, ...]
    left: tuple[int, ...]
    #: called on the physics thread after the swap's tick with what it replaced (the old
    #: room and data), which it hands to `_retire` from wherever it runs
    done: Callable[[list[object]], None]


@dataclass(frozen=True)
class _Call:
    fn: Callable[[MainSimulation], Any]
    future: concurrent.futures.Future[Any]


class Room:
    def __init__(
        self,
        name: str,
        scene: Scene,
        config: RoomConfig | None = None,
        *,
        spawns: list[Placement] | None = None,
        clock: Clock = time.monotonic,
        sleep: Callable[[float], None] = time.sleep,
        realtime_slots: RealtimeSlots = REALTIME_SLOTS,
        avatar_slots: int = 0,
    ) -> None:
        """realtime_slots: how many rooms' physics threads may run real-time at once
        (shared by the process's rooms unless a test gives a room its own).
        avatar_slots: compile the room once with this many empty avatar slots, so that
        joins and leaves of the default avatar's topology are written in place, not
        recompiled (`MainSimulation`'s `slots`; 0, the default: every change recompiles)."""
        self.name = name
        self._realtime_slots = realtime_slots
        self.config = config or RoomConfig()
        self.scene = scene
        self.sim = MainSimulation(scene, self.config.timestep, slots=avatar_slots)
        self.idle = IdleGate()  # the physics thread lends its sleeps to the compile thread
        self.spawns = spawns or default_spawns()
        self.metrics = RoomMetrics()
        self.tokens = Tokens(clock)
        self._clock = clock
        self.members = Membership(
            name, self.sim, self.config, self.spawns, self.metrics, self.idle, self._install, clock
        )
        self._jobs: queue.SimpleQueue[_Swap | _Call] = queue.SimpleQueue()
        self._listeners: list[Callable[[Snapshot], None]] = []
        self._failure_listeners: list[Callable[[BaseException], None]] = []
        self._pending_joined: list[int] = []
        self._pending_left: list[int] = []
        self.error: BaseException | None = None  # what stopped the physics thread, if anything
        self.ticker = Ticker(
            self.config.timestep,
            self._step,
            clock=clock,
            sleep=sleep,
            idle=self.idle,
            name=f"room-{name}",
            on_priority=self._priority_changed,
            on_error=self._failed,
        )
        self.ticker.before_tick.add(self._tick_jobs)
        self.ticker.after_step.add(self._snapshot_if_due)
        self.ticker.after_tick.add(self._count_tick)
        self.ticker.after_tick.add(self._finish_swaps)
        # swaps installed this tick: what they replaced (to drop) and whom to tell
        self._swapped: list[tuple[list[object], Callable[[list[object]], None]]] = []
        self._next_snap = 0.0
        self._window = (0.0, 0.0)  # (clock, sim time) at the start of the RTF window

    # --- lifecycle ------------------------------------------------------------

    def start(self) -> None:
        if self.ticker.running or self.error is not None:
            return
        self.ticker.priority = PhysicsPriority(self.config.realtime_priority, self._realtime_slots)
        self._next_snap = float(self.sim.data.time)
        self._window = (self._clock(), float(self.sim.data.time))
        self.idle.start()
        self.ticker.start()

    def stop(self) -> None:
        self.ticker.stop()
        self.idle.stop()  # a compile waiting for a sleep goes ahead
        self._run_jobs()  # whatever was handed over last: nobody waits forever

    @property
    def running(self) -> bool:
        return self.ticker.running

    def on_snapshot(self, listener: Callable[[Snapshot], None]) -> Callable[[], None]:
        """Call `listener(snapshot)` from the physics thread for every snapshot (it may read
        `sim` there; an exception it raises is logged and passed over).
        -> a function that removes the listener."""
        self._listeners = [*self._listeners, listener]  # copied: the thread iterates it

        def remove() -> None:
            self._listeners = [f for f in self._listeners if f is not listener]

        return remove

    def on_failure(self, listener: Callable[[BaseException], None]) -> None:
        """Call `listener(error)` from the physics thread if it fails (the room is then
        closed: the server says Bye to its connections)."""
        self._failure_listeners = [*self._failure_listeners, listener]

    def call(self, fn: Callable[[MainSimulation], T]) -> concurrent.futures.Future[T]:
        """Run `fn(sim)` on the physics thread between two ticks (at once if it is not
        running); the future holds its result. For tools and tests that must read or
        change the simulation without racing the tick."""
        future: concurrent.futures.Future[T] = concurrent.futures.Future()
        self._jobs.put(_Call(fn, future))
        if not self.running:
            self._run_jobs()
        return future

    # --- the physics thread ---------------------------------------------------------

    def _failed(self, e: BaseException) -> None:
        """The physics thread raised: the room is closed (on that thread, as it ends)."""
        self.error = e
        self.members.closed = f"room {self.name!r} has stopped: its physics failed"
        with self.metrics.lock:
            self.metrics.physics_failures += 1
        log.error(
            "room %r: the physics thread failed at tick %d and the room is closed: %s: %s",
            self.name,
            self.sim.tick,
            type(e).__name__,
            e,
            exc_info=log.isEnabledFor(logging.DEBUG),
        )
        self.idle.stop()
        self._run_jobs()  # a join waiting for its swap gets it (and its Welcome) now
        for listener in self._failure_listeners:
            try:
                listener(e)
            except Exception:
                log.exception("room %r: a failure listener failed", self.name)

    def _priority_changed(self, p: PhysicsPriority) -> None:
        with self.metrics.lock:
            self.metrics.physics_realtime = int(p.realtime)
        if p.realtime:
            log.info("room %r: the physics thread runs real-time", self.name)
        elif p.refused:
            log.warning(
                "room %r: the OS refused the physics thread real-time scheduling (it needs "
                "CAP_SYS_NICE or RLIMIT_RTPRIO >= %d); ticks are more exposed to a busy host",
                self.name,
                p.priority,
            )
        elif p.enabled:
            log.info(
                "room %r: the physics thread runs with normal scheduling (behind real time, "
                "or all %d real-time slots taken: one core is kept for the rest)",
                self.name,
                p.slots.slots,
            )

    def _step(self) -> None:
        """The tick's work: every player's record, then the simulation's step."""
        with self.members.lock:
            players = list(self.members.players.values())
        rejected = apply_records(self.sim, players, self.sim.tick, self._clock())
        if rejected:
            with self.metrics.lock:
                self.metrics.rejected += rejected
        self.sim.step()

    def _snapshot_if_due(self, _tick: int) -> None:
        sim_time = float(self.sim.data.time)
        if sim_time < self._next_snap - 1e-9:
            return
        # keep the phase: snapshots every 1/rate on average, on tick boundaries
        snap_dt = 1.0 / self.config.snapshot_rate
        self._next_snap += snap_dt
        if self._next_snap <= sim_time:
            self._next_snap = sim_time + snap_dt
        joined, left = self._pending_joined, self._pending_left
        self._pending_joined, self._pending_left = [], []
        snap = build_snapshot(self.sim, joined, left)
        for listener in self._listeners:
            try:
                listener(snap)
            except Exception:  # a listener's bug must not stop the physics
                log.exception("room %r: a snapshot listener failed", self.name)

    def _count_tick(self, t: Tick) -> None:
        h = self.config.timestep
        late = t.overrun
        sim_time = float(self.sim.data.time)
        with self.metrics.lock:
            m = self.metrics
            m.tick_seconds.observe(t.end - t.stepped)
            m.lateness_seconds.observe(max(late, 0.0))
            m.resets = sum(self.sim.resets.values())
            start, start_sim = self._window
            if t.end - start >= 1.0:
                m.realtime_factor = (sim_time - start_sim) / (t.end - start)
                self._window = (t.end, sim_time)
            if self.members.changing:
                m.join_lateness_steps = max(m.join_lateness_steps, late / h)
                m.join_ticks += 1

    def _tick_jobs(self, _tick: int) -> None:
        """The tick's jobs; who waits for a swap is told after the tick (`_finish_swaps`)."""
        self._run_jobs(defer=True)

    def _finish_swaps(self, _tick: object = None) -> None:
        """Wake whoever waits for each of this tick's swaps, handing them what it replaced:
        at the end of the tick, just before the physics thread sleeps, so that no woken
        thread takes the GIL from the tick's step (with the 0.5 ms switch interval, the
        asyncio side did). The waiter, not the physics thread, then wakes the background
        thread that drops the old model (`_retire`)."""
        swapped, self._swapped = self._swapped, []
        for retired, done in swapped:
            done(retired)

    def _retire(self, retired: list[object]) -> None:
        background_executor().submit(self._dispose, retired)

    def _run_jobs(self, _tick: int = 0, defer: bool = False) -> None:
        self._finish_swaps()  # (deferred by a tick that never ended: the thread stopped)
        while True:
            try:
                job = self._jobs.get_nowait()
            except queue.Empty:
                if not defer:
                    self._finish_swaps()
                return
            if isinstance(job, _Call):
                if job.future.set_running_or_notify_cancel():
                    try:
                        job.future.set_result(job.fn(self.sim))
                    except BaseException as e:
                        job.future.set_exception(e)
                continue
            retired: list[object] = [self.sim.swap(job.room)]
            self._pending_joined += job.joined
            self._pending_left += job.left
            self._swapped.append((retired, job.done))

    def _dispose(self, retired: list[object]) -> None:
        """Drop a swapped-out model and data (their last reference) while the physics
        thread sleeps: freeing them holds the GIL for about half a millisecond."""
        self.idle.wait()
        retired.clear()

    async def _install(
        self, planned: RoomModel, joined: tuple[int, ...], left: tuple[int, ...]
    ) -> None:
        """Have the physics thread swap `planned` in at its next tick; wait until it is."""
        if not self.running:
            self._jobs.put(_Swap(planned, joined, left, self._retire))
            self._run_jobs()
            return
        loop = asyncio.get_running_loop()
        done: asyncio.Future[None] = loop.create_future()

        def finished(retired: list[object]) -> None:
            def resolve() -> None:
                self._retire(retired)
                if not done.done():
                    done.set_result(None)

            try:
                loop.call_soon_threadsafe(resolve)
            except RuntimeError:  # the loop is gone: nobody waits
                self._retire(retired)

        self._jobs.put(_Swap(planned, joined, left, finished))
        if not self.running:  # it stopped meanwhile: make the change here
            self._run_jobs()
        await done

    def applied_steps(self) -> dict[int, int]:
        """player id -> the client step last played into their avatar (players with none
        yet are left out): the echo each player's snapshot carries. Read it on the physics
        thread (a snapshot listener) to match the snapshot just taken."""
        with self.members.lock:
            players = list(self.members.players.values())
        return {int(p.player_id): p.applied_step for p in players if p.applied_step is not None}

    # --- membership (asyncio side) --------------------------------------------------

    @property
    def players(self) -> dict[int, Player]:
        """The players by id (read under `members.lock` from other threads)."""
        return self.members.players

    async def join(
        self,
        name: str,
        avatar: AvatarModel,
        method: Method,
        mode: Mode,
        alive: Callable[[], bool] | None = None,
    ) -> Player:
        """Add a player's avatar to the running room (refusals raise JoinError; see
        `Membership.join` for `alive`, whether the joining connection is still there)."""
        if alive is None:
            return await self.members.join(name, avatar, method, mode)
        return await self.members.join(name, avatar, method, mode, alive)

    async def leave(self, player_id: int, generation: int | None = None) -> bool:
        """Remove a player and their avatar (see `Membership.leave`)."""
        return await self.members.leave(player_id, generation)

    def disconnected(self, player_id: int, generation: int | None = None) -> None:
        """The connection dropped: the avatar waits `resume_s` (see `Membership`)."""
        self.members.disconnected(player_id, generation)

    def resume(self, resume_id: str) -> Player | None:
        """Give a player back to a new connection (see `Membership.resume`)."""
        return self.members.resume(resume_id)

    async def expire(self) -> list[int]:
        """Remove players whose resume window has passed."""
        return await self.members.expire()

    # --- records ------------------------------------------------------------

    def push(self, player_id: int, msg: Upstream, arrival: float) -> None:
        """Queue a batch from a player's own connection (see `records.push`; raises
        ConfigError when its arrays do not fit the player's avatar)."""
        with self.members.lock:
            p = self.members.players.get(player_id)
        if p is not None and (late := push(p, msg, arrival)):
            with self.metrics.lock:
                self.metrics.records_late += late

    # --- reading ------------------------------------------------------------

    @property
    def server_time(self) -> float:
        return float(self.sim.data.time)

    @property
    def tick(self) -> int:
        return self.sim.tick

    def info(self) -> dict[str, Any]:
        players = self.members.info()
        ghosts = set(self.sim.ghosts.players)  # one C-level copy of the tick thread's dict
        for p in players:  # placed inside another avatar: passes through the others for now
            p["ghost"] = p["id"] in ghosts
        with self.metrics.lock:
            rtf = self.metrics.realtime_factor
            p99 = self.metrics.tick_seconds.quantile(0.99)
            join_late = self.metrics.join_lateness_steps
            join_ticks = self.metrics.join_ticks
            realtime = bool(self.metrics.physics_realtime)
        return {
            "name": self.name,
            "scene": self.scene.name,
            "props": [p.name for p in self.scene.props],
            "players": players,
            "timestep": self.config.timestep,
            "snapshot_rate": self.config.snapshot_rate,
            "max_players": self.config.max_players,
            "require_token": self.config.require_token,
            "resume_s": self.config.resume_s,
            "running": self.running,
            "tick": self.sim.tick,
            "server_time": self.server_time,
            "realtime_factor": rtf,
            "tick_p99_s": p99,
            "join_lateness_max_steps": join_late,
            "join_ticks": join_ticks,
            "physics_realtime": realtime,
        }

    def geometry(self) -> dict[str, Any]:
        with self.members.lock:
            names: dict[int, str] = {p.player_id: p.name for p in self.members.players.values()}
        return room_geometry(self.sim.room, names)
