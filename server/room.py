"""A room: one main simulation, its physics thread, its players.

Threads and ownership:
- the physics thread owns `sim` once started: it applies each player's
  record (from the jitter buffers), steps at a fixed rate against an injected
  clock, and emits a Snapshot every 1/snapshot_rate seconds of simulated time.
  It runs real-time where the OS grants it, and gives that up while it cannot
  keep real time (`pliant.server.threads`);
- the asyncio side (app.py) fills jitter buffers and asks for joins and
  leaves. A join compiles the new model on a background thread of the lowest
  OS priority and hands it to the physics thread, which swaps it in at a tick
  boundary, so ticks never wait for a compile (nor for a core: on a small
  machine a compile at normal priority delayed ticks by several steps; MuJoCo's
  spec parser and compiler also hold the GIL for a millisecond or more at a
  time, which is why the interpreter's switch interval is lowered). Membership changes
  are serialised (one plan and swap at a time), so two joins never plan
  against the same room or take the same place.
- anything else that must touch `sim` while the thread runs goes through
  `call`, which runs a function on the physics thread between two ticks.
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import contextlib
import logging
import queue
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, TypeVar

import numpy as np
import numpy.typing as npt

from pliant.server.auth import Tokens
from pliant.server.config import RoomConfig
from pliant.server.idle import IdleGate
from pliant.server.metrics import RoomMetrics
from pliant.server.player import Player
from pliant.server.simulation import Command, MainSimulation
from pliant.server.snapshot import build_snapshot
from pliant.server.threads import (
    REALTIME_SLOTS,
    SWITCH_INTERVAL_S,
    PhysicsPriority,
    RealtimeSlots,
    background_executor,
    in_background,
)
from pliant.shared.avatar import AvatarModel
from pliant.shared.config import Method
from pliant.shared.control.tracker import PliantTracker
from pliant.shared.errors import ConfigError, PliantError
from pliant.shared.protocol import JitterBuffer, Snapshot, Upstream
from pliant.shared.protocol.messages import Mode, PlayerId
from pliant.shared.room.geometry import room_geometry
from pliant.shared.room.model import AvatarEntry, Placement, RoomModel
from pliant.shared.room.scene import Scene

Clock = Callable[[], float]
Array = npt.NDArray[np.float64]
T = TypeVar("T")

log = logging.getLogger("pliant.room")


class JoinError(PliantError):
    """A join was refused; `code` is the protocol's refusal code."""

    def __init__(self, code: str, message: str):
        super().__init__(message)
        self.code = code


@dataclass(frozen=True)
class TickEvent:
    """One tick as the physics thread ran it (see `Room.on_tick`), on the room's clock
    [s]: `start` before any membership change it installed, `end` after its step and
    snapshot; `deadline` is when it was due to start."""

    tick: int  # the simulation's tick count after it
    start: float
    end: float
    deadline: float

    @property
    def lateness(self) -> float:
        return self.start - self.deadline


@dataclass(frozen=True)
class SwapEvent:
    """A membership change as the physics thread made it (see `Room.on_swap`).

    `before` and `after` hold (qpos, qvel) of every avatar just before and just after
    the swap, by player id; `seconds` is the wall time the swap took on the tick thread.
    """

    tick: int
    joined: tuple[int, ...]
    left: tuple[int, ...]
    seconds: float
    before: dict[int, tuple[Array, Array]]
    after: dict[int, tuple[Array, Array]]


@dataclass(frozen=True)
class _Swap:
    room: RoomModel
    joined: tuple[int, ...]
    left: tuple[int, ...]
    done: Callable[[], None]


@dataclass(frozen=True)
class _Call:
    fn: Callable[[MainSimulation], Any]
    future: concurrent.futures.Future[Any]


def default_spawns(n: int = 64) -> list[Placement]:
    """Play spaces on a 2 m grid, four to a row, everyone facing +X."""
    return [Placement(2.0 * (k % 4), 2.0 * (k // 4), 0.0) for k in range(n)]


def _states(sim: MainSimulation) -> dict[int, tuple[Array, Array]]:
    return {pid: (sim.qpos(pid), sim.qvel(pid)) for pid in sim.room.avatars}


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
    ) -> None:
        """realtime_slots: how many rooms' physics threads may run real-time at once
        (shared by the process's rooms unless a test gives a room its own)."""
        self.name = name
        self._realtime_slots = realtime_slots
        self.config = config or RoomConfig()
        self.scene = scene
        self.sim = MainSimulation(scene, self.config.timestep)
        self.idle = IdleGate()  # the physics thread lends its sleeps to the compile thread
        self.spawns = spawns or default_spawns()
        self.metrics = RoomMetrics()
        self.tokens = Tokens(clock)
        self.players: dict[int, Player] = {}
        self._clock, self._sleep = clock, sleep
        self._lock = threading.Lock()
        self._jobs: queue.SimpleQueue[_Swap | _Call] = queue.SimpleQueue()
        self._membership: asyncio.Lock | None = None
        self._next_id = 1
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._listeners: list[Callable[[Snapshot], None]] = []
        self._swap_listeners: list[Callable[[SwapEvent], None]] = []
        self._tick_listeners: list[Callable[[TickEvent], None]] = []
        self._pending_joined: list[int] = []
        self._pending_left: list[int] = []
        self._in_join = 0
        self.error: BaseException | None = None  # what stopped the physics thread, if anything

    # --- lifecycle ------------------------------------------------------------

    def start(self) -> None:
        if self._thread is None:
            if sys.getswitchinterval() > SWITCH_INTERVAL_S:
                sys.setswitchinterval(SWITCH_INTERVAL_S)
            self._stop.clear()
            self.idle.start()
            self._thread = threading.Thread(target=self._run, name=f"room-{self.name}", daemon=True)
            self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        self.idle.stop()  # a compile waiting for a sleep goes ahead
        if self._thread is not None:
            self._thread.join(timeout=5.0)
            self._thread = None
        self._run_jobs()  # whatever was handed over last: nobody waits forever

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def on_snapshot(self, listener: Callable[[Snapshot], None]) -> Callable[[], None]:
        """Call `listener(snapshot)` from the physics thread for every snapshot (it may read
        `sim` there). -> a function that removes the listener."""
        self._listeners = [*self._listeners, listener]  # copied: the thread iterates it

        def remove() -> None:
            self._listeners = [f for f in self._listeners if f is not listener]

        return remove

    def on_swap(self, listener: Callable[[SwapEvent], None]) -> Callable[[], None]:
        """Call `listener(event)` from the physics thread after every membership change.
        -> a function that removes the listener."""
        self._swap_listeners = [*self._swap_listeners, listener]

        def remove() -> None:
            self._swap_listeners = [f for f in self._swap_listeners if f is not listener]

        return remove

    def on_tick(self, listener: Callable[[TickEvent], None]) -> Callable[[], None]:
        """Call `listener(event)` from the physics thread after every tick (for
        benchmarks: it costs the tick a call). -> a function that removes it."""
        self._tick_listeners = [*self._tick_listeners, listener]

        def remove() -> None:
            self._tick_listeners = [f for f in self._tick_listeners if f is not listener]

        return remove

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

    def _run(self) -> None:
        priority = PhysicsPriority(self.config.realtime_priority, self._realtime_slots)
        priority.start()
        self._priority_changed(priority)
        try:
            self._loop(priority)
        except BaseException as e:  # a bug: say so, and let /healthz report the room
            self.error = e
            log.exception("room %r: the physics thread stopped", self.name)
        finally:
            priority.stop()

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

    def _tell(self, listeners: list[Callable[[Any], None]], what: object) -> None:
        for listener in listeners:
            try:
                listener(what)
            except Exception:  # a listener's bug must not stop the physics
                log.exception("room %r: a listener failed", self.name)

    def _loop(self, priority: PhysicsPriority) -> None:
        """priority: the thread's scheduling, told of every tick (it keeps real time
        only while the thread does)."""
        h = self.config.timestep
        snap_dt = 1.0 / self.config.snapshot_rate
        next_snap = float(self.sim.data.time)
        deadline = self._clock()
        window_start, window_sim = deadline, float(self.sim.data.time)
        while not self._stop.is_set():
            start = self._clock() if self._tick_listeners else 0.0
            self._run_jobs()
            now = self._clock()
            t0 = now
            self._apply_records(now)
            self.sim.step()
            sim_time = float(self.sim.data.time)
            if sim_time >= next_snap - 1e-9:
                # keep the phase: snapshots every snap_dt on average, on tick boundaries
                next_snap += snap_dt
                if next_snap <= sim_time:
                    next_snap = sim_time + snap_dt
                self._emit()
            t1 = self._clock()
            if self._tick_listeners:
                tick = TickEvent(self.sim.tick, start, t1, deadline)
                self._tell(self._tick_listeners, tick)
            deadline += h
            late = t1 - deadline
            with self.metrics.lock:
                self.metrics.tick_seconds.observe(t1 - t0)
                self.metrics.lateness_seconds.observe(max(late, 0.0))
                self.metrics.resets = sum(self.sim.resets.values())
                if t1 - window_start >= 1.0:
                    self.metrics.realtime_factor = (sim_time - window_sim) / (t1 - window_start)
                    window_start, window_sim = t1, sim_time
                if self._in_join:
                    m = self.metrics
                    m.join_lateness_steps = max(m.join_lateness_steps, late / h)
                    m.join_ticks += 1
            if priority.tick(t1, -late):
                self._priority_changed(priority)
            if late < 0:
                with self.idle.lend(-late):
                    self._sleep(-late)
            elif late > 0.25:  # far behind (a stall): do not try to catch up in a burst
                deadline = self._clock()

    def _run_jobs(self) -> None:
        while True:
            try:
                job = self._jobs.get_nowait()
            except queue.Empty:
                return
            if isinstance(job, _Call):
                if job.future.set_running_or_notify_cancel():
                    try:
                        job.future.set_result(job.fn(self.sim))
                    except BaseException as e:
                        job.future.set_exception(e)
                continue
            t0 = time.perf_counter()
            before = _states(self.sim) if self._swap_listeners else {}
            retired: list[object] = [self.sim.swap(job.room)]
            seconds = time.perf_counter() - t0
            background_executor().submit(self._dispose, retired)
            self._pending_joined += job.joined
            self._pending_left += job.left
            if self._swap_listeners:
                event = SwapEvent(
                    self.sim.tick, job.joined, job.left, seconds, before, _states(self.sim)
                )
                self._tell(self._swap_listeners, event)
            job.done()

    def _dispose(self, retired: list[object]) -> None:
        """Drop a swapped-out model and data (their last reference) while the physics
        thread sleeps: freeing them holds the GIL for about half a millisecond."""
        self.idle.wait()
        retired.clear()

    def _apply_records(self, now: float) -> None:
        sim = self.sim
        with self._lock:
            players = list(self.players.values())
        for p in players:
            if p.player_id not in sim.room.avatars:
                continue
            with p.lock:
                rec, status = p.jitter.pop(sim.tick, now)
            p.status = status
            if rec is None:
                continue
            try:
                cmd = Command.of_record(p.avatar, rec)  # checked on arrival; clamped here
                if not p.placed:
                    sim.reset_avatar(p.player_id, cmd.target)
                    if p.tracker is not None:
                        p.tracker.reset(cmd.target)
                    p.placed = True
                if p.tracker is not None:  # thin: the room tracks, on the clamped targets
                    tracked = p.tracker.step(cmd.target, cmd.k_stiff, cmd.target_velocity)
                    cmd = cmd.with_torque(p.avatar, tracked.torque)
                sim.set_command(p.player_id, cmd)
            except ConfigError:
                with self.metrics.lock:
                    self.metrics.rejected += 1

    def _emit(self) -> None:
        joined, left = self._pending_joined, self._pending_left
        self._pending_joined, self._pending_left = [], []
        snap = build_snapshot(self.sim, joined, left)
        self._tell(self._listeners, snap)

    # --- membership (asyncio side) --------------------------------------------------

    def _lock_membership(self) -> asyncio.Lock:
        if self._membership is None:
            self._membership = asyncio.Lock()
        return self._membership

    async def _change(self, add: list[AvatarEntry], remove: list[int]) -> None:
        """Compile off the tick thread, swap on it, wait until it is in.

        The caller holds the membership lock."""
        self._in_join += 1
        try:
            planned = await in_background(self.sim.plan, add, remove, self.idle.wait)
            joined = tuple(e.player_id for e in add)
            if not self.running:
                self._jobs.put(_Swap(planned, joined, tuple(remove), lambda: None))
                self._run_jobs()
                return
            loop = asyncio.get_running_loop()
            done: asyncio.Future[None] = loop.create_future()

            def finished() -> None:
                def resolve() -> None:
                    if not done.done():
                        done.set_result(None)

                with contextlib.suppress(RuntimeError):  # the loop is gone: nobody waits
                    loop.call_soon_threadsafe(resolve)

            self._jobs.put(_Swap(planned, joined, tuple(remove), finished))
            if not self.running:  # it stopped meanwhile: make the change here
                self._run_jobs()
            await done
        finally:
            self._in_join -= 1

    def _free_spawn(self) -> Placement:
        """The first play space no avatar is placed at (the caller holds the membership
        lock, so two joins never take the same one)."""
        used = {(e.placement.x, e.placement.y) for e in self.sim.entries}
        for s in self.spawns:
            if (s.x, s.y) not in used:
                return s
        raise JoinError("room_full", f"room {self.name!r} has no free place")

    def _count_players(self) -> None:
        with self.metrics.lock:
            self.metrics.players = len(self.players)

    async def join(self, name: str, avatar: AvatarModel, method: Method, mode: Mode) -> Player:
        """Add a player's avatar to the running room (refusals raise JoinError)."""
        async with self._lock_membership():
            with self._lock:
                if len(self.players) >= self.config.max_players:
                    raise JoinError(
                        "room_full", f"room {self.name!r} is full ({self.config.max_players})"
                    )
                pid = self._next_id
            entry = AvatarEntry(pid, avatar, method, self._free_spawn())
            h = self.config.timestep
            tracker = PliantTracker(avatar) if mode == "thin" and method is Method.PLIANT else None
            player = Player(
                PlayerId(pid), name, avatar, method, mode, JitterBuffer(h), tracker=tracker
            )
            with self._lock:
                self._next_id += 1
                self.players[pid] = player
            self._count_players()
            try:
                await self._change([entry], [])
            except BaseException:
                with self._lock:
                    self.players.pop(pid, None)
                self._count_players()
                raise
        return player

    async def leave(self, player_id: int, generation: int | None = None) -> bool:
        """Remove a player and their avatar. With `generation`, only if the player was not
        taken over by a later connection (a resume) meanwhile. -> whether it was removed."""
        async with self._lock_membership():
            with self._lock:
                p = self.players.get(player_id)
                if p is None or (generation is not None and p.generation != generation):
                    return False
                del self.players[player_id]
            self._count_players()
            if player_id in self.sim.room.avatars:
                await self._change([], [player_id])
            return True

    def disconnected(self, player_id: int, generation: int | None = None) -> None:
        """The connection dropped: hold the avatar for `resume_s`, then it is removed.

        With `generation`, nothing happens if a later connection has taken the player over."""
        with self._lock:
            p = self.players.get(player_id)
            if p is not None and (generation is None or p.generation == generation):
                p.connected = False
                p.disconnected_at = self._clock()

    def resume(self, resume_id: str) -> Player | None:
        """Give a player back to a new connection (`resume_id` from their Welcome).

        A player whose old connection is still thought alive is taken over: its
        `generation` moves on, so the old connection's end no longer touches it."""
        with self._lock:
            for p in self.players.values():
                if p.resume_id == resume_id:
                    p.connected = True
                    p.disconnected_at = None
                    p.generation += 1
                    with p.lock:
                        p.jitter = JitterBuffer(self.config.timestep)
                    p.placed = False
                    return p
        return None

    async def expire(self) -> list[int]:
        """Remove players whose resume window has passed."""
        now = self._clock()
        with self._lock:
            gone = [
                (p.player_id, p.generation)
                for p in self.players.values()
                if not p.connected
                and p.disconnected_at is not None
                and now - p.disconnected_at >= self.config.resume_s
            ]
        removed: list[int] = []
        for pid, generation in gone:
            with self._lock:
                p = self.players.get(pid)
                still = p is not None and not p.connected and p.generation == generation
            if still and await self.leave(pid, generation):
                removed.append(pid)
        return removed

    # --- records ------------------------------------------------------------

    def push(self, player_id: int, msg: Upstream, arrival: float) -> None:
        """Queue a batch from a player's own connection (the protocol layer has checked
        its values). Raises ConfigError, queueing nothing, when its arrays do not fit the
        player's avatar: the tick applies records without checking them again."""
        with self._lock:
            p = self.players.get(player_id)
        if p is None:
            return
        want = p.avatar.nv
        nq = msg.targets.shape[1]
        nv = None if msg.torques is None else msg.torques.shape[1]
        if nq != want or (nv is not None and nv != want):
            got = f"{nq} targets" + ("" if nv is None else f" and {nv} torques")
            raise ConfigError(f"your avatar has {want} DoFs; got {got}")
        with p.lock:
            p.jitter.push_upstream(msg, arrival)

    # --- reading ------------------------------------------------------------

    @property
    def server_time(self) -> float:
        return float(self.sim.data.time)

    @property
    def tick(self) -> int:
        return self.sim.tick

    def info(self) -> dict[str, Any]:
        with self._lock:
            players = [
                {
                    "id": p.player_id,
                    "name": p.name,
                    "method": p.method.value,
                    "mode": p.mode,
                    "connected": p.connected,
                    "playout": None if p.status is None else p.status.value,
                }
                for p in self.players.values()
            ]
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
        with self._lock:
            names: dict[int, str] = {p.player_id: p.name for p in self.players.values()}
        return room_geometry(self.sim.room, names)
