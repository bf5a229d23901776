"""Rooms over cores: how much simulated work k rooms of one process get done at once.

`rooms` runs k = 1, 2, 3, 4 rooms of `pairs` N side by side, each on a thread
of its own driven by the room's `Ticker` as the server runs it (`Room.start`
gives every room its own physics thread in one process), but unpaced: each
tick starts as soon as the last one ended, so a room does as much work as its
core lets it. A tick is the bench's room tick: every avatar its recorded
command (`send`), `MainSimulation.step`, a Snapshot every 1/SNAPSHOT_RATE s of
simulated time (`build_snapshot`, as `Room` does). The rooms start together
(a barrier) and each stops after `seconds` of wall time; its ticks count.

`throughput_ratio` is the total simulated avatar-steps per second of k rooms
over one room's (k = 1 in the same run). With a free core per room it is k;
what the rooms cannot run at once is what holds the GIL: `mj_step` releases
it, the Python around it (the commands, the divergence checks, the snapshot)
does not. `gil_fraction` bounds that from one room alone: the share of its
tick not spent inside `mj_step` (MuJoCo's own step timer), so that k threads
get at most min(k, cores, 1 / gil_fraction) rooms' work (Amdahl). The same
rooms in worker processes (`mode="processes"`, no shared GIL) show what the
cores alone allow.
"""

from __future__ import annotations

import multiprocessing
import multiprocessing.synchronize
import os
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import mujoco

from pliant.bench.server_workload import WARMUP, Slot, Workload, build_room, layout
from pliant.server.command import Command
from pliant.server.simulation import MainSimulation
from pliant.server.snapshot import build_snapshot
from pliant.server.threads import SWITCH_INTERVAL_S
from pliant.server.ticker import Ticker
from pliant.shared.config import KStiff
from pliant.shared.protocol.jitter import Record

ROOM_COUNTS = (1, 2, 3, 4)
ROOM_AVATARS = 16  # pairs of 16 per room
ROOM_SECONDS = 3.0  # [s] of wall time each room ticks per measurement
SNAPSHOT_RATE = 60.0  # [Hz] of simulated time, as the room's default
MODES = ("threads", "processes")


@dataclass
class _Bench:
    """One room of the measurement: its simulation, its script position, its counts."""

    sim: MainSimulation
    w: Workload
    slots: list[Slot]
    k: int
    ticks: int = 0
    next_snap: float = 0.0
    wall_s: float = 0.0
    mj_step_s: float = 0.0  # MuJoCo's own step timer over the timed ticks [s]
    cpu_s: float = 0.0  # CPU time of its thread over the timed ticks [s]

    def tick(self) -> None:
        k, scripts = self.k, self.w.scripts
        for s in self.slots:
            i = k - s.delay
            sc = scripts[s.script] if i >= 0 else scripts["stance"]
            i = sc.index(i if i >= 0 else k)
            rec = Record(sc.target[i], KStiff(sc.k_stiff), sc.torque[i], sc.velocity[i])
            self.sim.set_command(s.entry.player_id, Command.of_record(s.entry.avatar, rec))
        self.k += 1
        self.sim.step()
        t = float(self.sim.data.time)
        if t >= self.next_snap - 1e-9:
            self.next_snap += 1.0 / SNAPSHOT_RATE
            build_snapshot(self.sim, [], [])
        self.ticks += 1


def _room(w: Workload, n: int) -> _Bench:
    slots = layout(w, "pairs", n)
    warmup = WARMUP + max(s.delay for s in slots)
    b = _Bench(build_room(slots, w.scripts, w.h), w, slots, 0)
    for _ in range(warmup):
        b.tick()
    b.ticks = 0
    b.next_snap = float(b.sim.data.time)
    return b


def _step_timer_s(sim: MainSimulation) -> float:
    return float(sim.data.timer[int(mujoco.mjtTimer.mjTIMER_STEP)].duration)


def _run(b: _Bench, seconds: float, start: Callable[[], object]) -> None:
    """Tick `b` unpaced on this thread through a Ticker (never sleeping) for `seconds`."""
    ticker = Ticker(1e-9, b.tick, name="bench-rooms", stall_s=float("inf"))
    t_mj = _step_timer_s(b.sim)
    start()
    t0, c0 = time.perf_counter(), time.thread_time()
    ticker.after_tick.add(lambda t: ticker.stop() if t.end - t0 >= seconds else None)
    ticker.run()
    b.wall_s = time.perf_counter() - t0
    b.cpu_s = time.thread_time() - c0
    b.mj_step_s = _step_timer_s(b.sim) - t_mj


def _threads(rooms: list[_Bench], seconds: float) -> None:
    if sys.getswitchinterval() > SWITCH_INTERVAL_S:  # as `Ticker.start` sets it for rooms
        sys.setswitchinterval(SWITCH_INTERVAL_S)
    barrier = threading.Barrier(len(rooms))
    threads = [
        threading.Thread(target=_run, args=(b, seconds, barrier.wait), name=f"room-{i}")
        for i, b in enumerate(rooms)
    ]
    for t in threads:
        t.start()
    for t in threads:
        t.join()


def _worker(
    w: Workload,
    n: int,
    seconds: float,
    barrier: multiprocessing.synchronize.Barrier,
    out: Any,
) -> None:
    b = _room(w, n)
    _run(b, seconds, barrier.wait)
    out.put((b.ticks, b.wall_s, b.mj_step_s, b.cpu_s))


def _processes(
    w: Workload, n: int, k: int, seconds: float
) -> list[tuple[int, float, float, float]]:
    ctx = multiprocessing.get_context("fork")  # the recorded workload is inherited
    barrier = ctx.Barrier(k)
    out = ctx.Queue()
    procs = [ctx.Process(target=_worker, args=(w, n, seconds, barrier, out)) for _ in range(k)]
    for p in procs:
        p.start()
    got = [out.get() for _ in procs]
    for p in procs:
        p.join()
    return got


def measure_rooms(
    w: Workload, k: int, n: int = ROOM_AVATARS, seconds: float = ROOM_SECONDS, mode: str = "threads"
) -> dict[str, Any]:
    """k rooms of `pairs` n ticking at once for `seconds` (see the module)."""
    if mode == "threads":
        rooms = [_room(w, n) for _ in range(k)]
        _threads(rooms, seconds)
        per = [(b.ticks, b.wall_s, b.mj_step_s, b.cpu_s) for b in rooms]
    elif mode == "processes":
        per = _processes(w, n, k, seconds)
    else:
        raise ValueError(f"unknown mode {mode!r} (one of {MODES})")
    steps_per_s = [p[0] / p[1] for p in per]
    ticks = sum(p[0] for p in per)
    wall = sum(p[1] for p in per)
    mj = sum(p[2] for p in per)
    cpu = sum(p[3] for p in per)
    return {
        "mode": mode,
        "rooms": k,
        "avatars_per_room": n,
        "seconds": seconds,
        "ticks": [p[0] for p in per],
        "avatar_steps_per_s": n * sum(steps_per_s),
        "room_realtime_factors": [w.h * s for s in steps_per_s],
        "tick_us": 1e6 * wall / max(ticks, 1),
        "mj_step_us": 1e6 * mj / max(ticks, 1),
        # of one room's tick, the share outside mj_step: the GIL's, at most
        "gil_fraction": 1.0 - mj / wall if wall > 0 else 0.0,
        # cores the rooms' threads got on average (CPU time over wall time): below
        # `rooms` while they wait for the GIL, or for cores other processes hold
        "cores_used": cpu / max(p[1] for p in per),
    }


def rooms(
    w: Workload,
    counts: Sequence[int] = ROOM_COUNTS,
    n: int = ROOM_AVATARS,
    seconds: float = ROOM_SECONDS,
    modes: Sequence[str] = MODES,
) -> list[dict[str, Any]]:
    """The rooms-per-machine curve: for each mode, each count of rooms (1 first: the
    ratio's base, measured in the same run), with `throughput_ratio` over one room's."""
    out = []
    for mode in modes:
        one = measure_rooms(w, 1, n, seconds, mode)
        for k in counts:
            r = one if k == 1 else measure_rooms(w, k, n, seconds, mode)
            r["throughput_ratio"] = r["avatar_steps_per_s"] / one["avatar_steps_per_s"]
            bound = 1.0 / max(one["gil_fraction"], 1e-9) if mode == "threads" else float(k)
            r["bound"] = min(float(k), float(_cpus()), bound)
            out.append(r)
    return out


def _cpus() -> int:
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1
