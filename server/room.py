"""A room: one main simulation, its physics thread, its players.

Threads and ownership:
- the physics thread owns `sim` once started: it applies each player's
  record (from the jitter buffers), steps at a fixed rate against an injected
  clock, and emits a Snapshot every 1/snapshot_rate seconds;
- the asyncio side (app.py) fills jitter buffers and asks for joins and
  leaves. A join compiles the new model in a worker thread (compiling
  releases the GIL) and hands it to the physics thread, which swaps it in
  at a tick boundary, so ticks never wait for a compile.
"""

from __future__ import annotations

import asyncio
import queue
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from pliant.server.auth import Tokens
from pliant.server.config import RoomConfig
from pliant.server.geometry import room_geometry
from pliant.server.metrics import RoomMetrics
from pliant.server.player import Player
from pliant.server.scene import Scene
from pliant.server.simulation import AvatarEntry, MainSimulation, Placement, RoomModel
from pliant.server.snapshot import build_snapshot
from pliant.shared.avatar import AvatarModel
from pliant.shared.config import Method
from pliant.shared.control.tracker import PliantTracker
from pliant.shared.errors import ConfigError, PliantError
from pliant.shared.protocol import JitterBuffer, Snapshot, Upstream

Clock = Callable[[], float]


class JoinError(PliantError):
    """A join was refused; `code` is the protocol's refusal code."""

    def __init__(self, code: str, message: str):
        super().__init__(message)
        self.code = code


@dataclass(frozen=True)
class _Swap:
    room: RoomModel
    joined: tuple[int, ...]
    left: tuple[int, ...]
    done: Callable[[], None]


def default_spawns(n: int = 64) -> list[Placement]:
    """Play spaces on a 2 m grid, four to a row, everyone facing +X."""
    return [Placement(2.0 * (k % 4), 2.0 * (k // 4), 0.0) for k in range(n)]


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
    ) -> None:
        self.name = name
        self.config = config or RoomConfig()
        self.scene = scene
        self.sim = MainSimulation(scene, self.config.timestep)
        self.spawns = spawns or default_spawns()
        self.metrics = RoomMetrics()
        self.tokens = Tokens()
        self.players: dict[int, Player] = {}
        self._clock, self._sleep = clock, sleep
        self._lock = threading.Lock()
        self._swaps: queue.SimpleQueue[_Swap] = queue.SimpleQueue()
        self._membership: asyncio.Lock | None = None
        self._next_id = 1
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._listeners: list[Callable[[Snapshot], None]] = []
        self._pending_joined: list[int] = []
        self._pending_left: list[int] = []
        self.max_join_lateness_steps = 0
        self._in_join = 0

    # --- lifecycle ------------------------------------------------------------

    def start(self) -> None:
        if self._thread is None:
            self._thread = threading.Thread(target=self._run, name=f"room-{self.name}", daemon=True)
            self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
            self._thread = None

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def on_snapshot(self, listener: Callable[[Snapshot], None]) -> None:
        """Call `listener(snapshot)` from the physics thread for every snapshot."""
        self._listeners.append(listener)

    # --- the physics thread ---------------------------------------------------------

    def _run(self) -> None:
        h = self.config.timestep
        snap_dt = 1.0 / self.config.snapshot_rate
        next_snap = 0.0
        deadline = self._clock()
        window_start, window_sim = deadline, float(self.sim.data.time)
        while not self._stop.is_set():
            self._swap_pending()
            now = self._clock()
            t0 = now
            self._apply_records(now)
            self.sim.step()
            t1 = self._clock()
            sim_time = float(self.sim.data.time)
            if sim_time >= next_snap:
                next_snap = sim_time + snap_dt
                self._emit()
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
                self.max_join_lateness_steps = max(
                    self.max_join_lateness_steps, int(max(late, 0.0) / h)
                )
            if late < 0:
                self._sleep(-late)
            elif late > 0.25:  # far behind (a stall): do not try to catch up in a burst
                deadline = self._clock()

    def _swap_pending(self) -> None:
        while True:
            try:
                swap = self._swaps.get_nowait()
            except queue.Empty:
                return
            self.sim.swap(swap.room)
            self._pending_joined += swap.joined
            self._pending_left += swap.left
            swap.done()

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
            if rec.targets.shape != (p.avatar.nv,):
                continue
            if not p.placed:
                sim.reset_avatar(p.player_id, p.avatar.clamp(rec.targets))
                if p.tracker is not None:
                    p.tracker.reset(p.avatar.clamp(rec.targets))
                p.placed = True
            torque = rec.torques
            if p.tracker is not None:
                torque = p.tracker.step(
                    p.avatar.clamp(rec.targets), rec.k_stiff, rec.target_velocities
                ).torque
            try:
                sim.set_command(
                    p.player_id, rec.targets, torque, rec.k_stiff, rec.target_velocities
                )
            except ConfigError:
                with self.metrics.lock:
                    self.metrics.rejected += 1

    def _emit(self) -> None:
        joined, left = self._pending_joined, self._pending_left
        self._pending_joined, self._pending_left = [], []
        snap = build_snapshot(self.sim, joined, left)
        for listener in self._listeners:
            listener(snap)

    # --- membership (asyncio side) --------------------------------------------------

    def _lock_membership(self) -> asyncio.Lock:
        if self._membership is None:
            self._membership = asyncio.Lock()
        return self._membership

    async def _change(self, add: list[AvatarEntry], remove: list[int]) -> None:
        """Compile off the tick thread, swap on it, wait until it is in."""
        async with self._lock_membership():
            self._in_join += 1
            try:
                planned = await asyncio.to_thread(self.sim.plan, add, remove)
                if not self.running:
                    self.sim.swap(planned)
                    self._pending_joined += [e.player_id for e in add]
                    self._pending_left += list(remove)
                    return
                loop = asyncio.get_running_loop()
                done: asyncio.Future[None] = loop.create_future()

                def finished() -> None:
                    loop.call_soon_threadsafe(done.set_result, None)

                joined = tuple(e.player_id for e in add)
                self._swaps.put(_Swap(planned, joined, tuple(remove), finished))
                await done
            finally:
                self._in_join -= 1

    def _free_spawn(self) -> Placement:
        used = {(e.placement.x, e.placement.y) for e in self.sim.entries}
        for s in self.spawns:
            if (s.x, s.y) not in used:
                return s
        raise JoinError("room_full", f"room {self.name!r} has no free place")

    async def join(self, name: str, avatar: AvatarModel, method: Method, mode: str) -> Player:
        """Add a player's avatar to the running room (refusals raise JoinError)."""
        with self._lock:
            if len(self.players) >= self.config.max_players:
                raise JoinError(
                    "room_full", f"room {self.name!r} is full ({self.config.max_players})"
                )
            pid = self._next_id
            self._next_id += 1
        h = self.config.timestep
        tracker = PliantTracker(avatar) if mode == "thin" and method is Method.PLIANT else None
        player = Player(pid, name, avatar, method, mode, JitterBuffer(h), tracker=tracker)
        entry = AvatarEntry(pid, avatar, method, self._free_spawn())
        with self._lock:
            self.players[pid] = player
        try:
            await self._change([entry], [])
        except Exception:
            with self._lock:
                self.players.pop(pid, None)
            raise
        return player

    async def leave(self, player_id: int) -> None:
        with self._lock:
            present = self.players.pop(player_id, None) is not None
        if present and player_id in self.sim.room.avatars:
            await self._change([], [player_id])

    def disconnected(self, player_id: int) -> None:
        """The connection dropped: hold the avatar for `resume_s`, then it is removed."""
        with self._lock:
            p = self.players.get(player_id)
            if p is not None:
                p.connected = False
                p.disconnected_at = self._clock()

    def resume(self, resume_id: str) -> Player | None:
        with self._lock:
            for p in self.players.values():
                if p.resume_id == resume_id and not p.connected:
                    p.connected = True
                    p.disconnected_at = None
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
                p.player_id
                for p in self.players.values()
                if not p.connected
                and p.disconnected_at is not None
                and now - p.disconnected_at >= self.config.resume_s
            ]
        for pid in gone:
            await self.leave(pid)
        return gone

    # --- records ------------------------------------------------------------

    def push(self, player_id: int, msg: Upstream, arrival: float) -> None:
        """Queue a batch from a player's own connection (shapes checked by the caller)."""
        with self._lock:
            p = self.players.get(player_id)
        if p is not None:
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
        return {
            "name": self.name,
            "scene": self.scene.name,
            "props": [p.name for p in self.scene.props],
            "players": players,
            "timestep": self.config.timestep,
            "snapshot_rate": self.config.snapshot_rate,
            "require_token": self.config.require_token,
            "tick": self.sim.tick,
            "server_time": self.server_time,
            "realtime_factor": rtf,
            "tick_p99_s": p99,
        }

    def geometry(self) -> dict[str, Any]:
        with self._lock:
            names = {p.player_id: p.name for p in self.players.values()}
        return room_geometry(self.sim.room, names)

    def avatar_pose(self, player_id: int) -> np.ndarray:
        """qpos of a player's avatar now (for tests and tools)."""
        return self.sim.qpos(player_id)
