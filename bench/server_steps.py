"""What one tick of a room costs: the step with N avatars, unpaced and paced in real time.

`measure` times `steps` ticks of a main simulation as fast as they run
(`run_ticks`: each tick hands every avatar its recorded command, as the
room does with the latest records, then `MainSimulation.step`), then the
same ticks again paced in real time through the room's own `Ticker`
(`paced`, on a thread set up as a room's physics thread: its switch
interval, real-time priority where granted, timer slack) for the lateness.
`record_path` times the room's record path alone (`records.apply_records`).
"""

from __future__ import annotations

import asyncio
import gc
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import mujoco
import numpy as np
import numpy.typing as npt

from pliant.bench.server_motions import Script
from pliant.bench.server_workload import WARMUP, Slot, Workload, build_room, layout, send
from pliant.server.records import apply_records
from pliant.server.room import Room
from pliant.server.simulation import MainSimulation
from pliant.server.snapshot import build_snapshot
from pliant.server.threads import PHYSICS_REALTIME_PRIORITY, PhysicsPriority, RealtimeSlots
from pliant.server.ticker import Tick, Ticker
from pliant.shared.avatar import AvatarModel
from pliant.shared.config import Method
from pliant.shared.protocol import PlayoutStatus, Upstream
from pliant.shared.room.model import RoomModel
from pliant.shared.room.scene import Scene

Array = npt.NDArray[np.float64]

RECORD_PLAYERS = 16
RECORD_TICKS = 600


def ms_summary(x: Array) -> dict[str, float]:
    """{p50, p99, max} of durations x [s], in ms."""
    return {
        "p50": 1e3 * float(np.percentile(x, 50)),
        "p99": 1e3 * float(np.percentile(x, 99)),
        "max": 1e3 * float(np.max(x)),
    }


@dataclass
class Timing:
    """Per-tick figures of one unpaced run.

    Attributes:
        send_s: (steps,) wall time of the set_command calls of a tick [s].
        step_s: (steps,) wall time of MainSimulation.step [s].
        step_cpu_s: CPU time of the ticking thread in all the steps [s] (unlike wall
            time, not inflated while other processes hold the cores).
        ncon: (steps,) contacts after each step.
        cross: contacts between avatars that belong to different groups (pairs).
        resets: avatars put back on their target after diverging.
        solver_iterations: (steps,) constraint-solver iterations of each step.
    """

    send_s: Array
    step_s: Array
    step_cpu_s: float
    ncon: npt.NDArray[np.int64]
    cross: int = 0
    resets: int = 0
    solver_iterations: npt.NDArray[np.int64] = field(
        default_factory=lambda: np.zeros(0, dtype=np.int64)
    )

    @property
    def tick_s(self) -> Array:
        out: Array = self.send_s + self.step_s
        return out


def run_ticks(
    sim: MainSimulation,
    slots: Sequence[Slot],
    scripts: dict[str, Script],
    steps: int,
    *,
    groups: dict[int, int] | None = None,
    start: int = 0,
) -> Timing:
    """Run `steps` ticks as fast as they go: every avatar its command, then the step.

    groups: player id -> group (pair) id; contacts between groups are counted.
    start: the scripts' step of the first tick.
    """
    clock = time.perf_counter
    send_s, step_s = np.empty(steps), np.empty(steps)
    ncon = np.empty(steps, dtype=np.int64)
    iters = np.empty(steps, dtype=np.int64)
    cross = 0
    owner = None
    if groups is not None:
        gp = sim.room.geom_player
        owner = np.array([groups.get(int(p), -1) if p >= 0 else -1 for p in gp])
    cpu = 0.0
    gc.collect()
    for k in range(steps):
        t0 = clock()
        send(sim, slots, scripts, start + k)
        t1 = clock()
        c1 = time.thread_time()
        sim.step()
        cpu += time.thread_time() - c1
        t2 = clock()
        send_s[k], step_s[k] = t1 - t0, t2 - t1
        d = sim.data
        ncon[k] = d.ncon
        iters[k] = int(d.solver_niter[0])
        if owner is not None and d.ncon:
            g1 = owner[d.contact.geom1[: d.ncon]]
            g2 = owner[d.contact.geom2[: d.ncon]]
            cross += int(np.count_nonzero((g1 >= 0) & (g2 >= 0) & (g1 != g2)))
    return Timing(send_s, step_s, cpu, ncon, cross, sum(sim.resets.values()), iters)


def physics_priority() -> PhysicsPriority:
    """A room physics thread's scheduling, with a real-time slot of its own."""
    return PhysicsPriority(PHYSICS_REALTIME_PRIORITY, RealtimeSlots(1))


def paced(
    step: Callable[[], None],
    steps: int,
    h: float,
    clock: Callable[[], float] = time.perf_counter,
    sleep: Callable[[float], None] = time.sleep,
) -> list[Tick]:
    """`steps` ticks of `step` every h [s], paced by the room's Ticker on a thread set up
    as a room's physics thread. -> every tick as the ticker ran it."""
    ticks: list[Tick] = []
    ticker = Ticker(
        h, step, clock=clock, sleep=sleep, priority=physics_priority(), name="bench-physics"
    )
    ticker.after_tick.add(ticks.append)
    gc.collect()
    ticker.start(ticks=steps)
    ticker.join()
    return ticks


def lateness(ticks: Sequence[Tick]) -> Array:
    """(len(ticks),) how late each tick started [s]."""
    return np.array([t.lateness for t in ticks])


#: MuJoCo's own timers (mjData.timer) that split a step, by the names the report uses:
#: collision is broadphase + narrowphase, constraint assembly `make` (and `project`),
#: `solver` the constraint solve (mjTIMER_CONSTRAINT), the rest the smooth dynamics.
STEP_PARTS = {
    "step": mujoco.mjtTimer.mjTIMER_STEP,
    "kinematics": mujoco.mjtTimer.mjTIMER_POS_KINEMATICS,
    "inertia": mujoco.mjtTimer.mjTIMER_POS_INERTIA,
    "collision_broad": mujoco.mjtTimer.mjTIMER_COL_BROAD,
    "collision_narrow": mujoco.mjtTimer.mjTIMER_COL_NARROW,
    "constraint_make": mujoco.mjtTimer.mjTIMER_POS_MAKE,
    "constraint_project": mujoco.mjtTimer.mjTIMER_POS_PROJECT,
    "velocity": mujoco.mjtTimer.mjTIMER_VELOCITY,
    "actuation": mujoco.mjtTimer.mjTIMER_ACTUATION,
    "solver": mujoco.mjtTimer.mjTIMER_CONSTRAINT,
    "advance": mujoco.mjtTimer.mjTIMER_ADVANCE,
}


def step_parts_s(d: mujoco.MjData) -> dict[str, float]:
    """MuJoCo's accumulated timer durations [s] of each part of the step so far."""
    return {name: float(d.timer[int(t)].duration) for name, t in STEP_PARTS.items()}


def measure(
    w: Workload,
    scenario: str,
    n: int,
    steps: int,
    configure: Callable[[RoomModel], None] | None = None,
    paced_too: bool = True,
    warmup: int = WARMUP,
) -> dict[str, Any]:
    """One run: `steps` ticks unpaced (timing), then the same ticks paced in real time (lateness).

    Both start from the same state and run untimed until every avatar has
    been acting for `warmup` ticks. us_per_step and realtime_factor are of
    MainSimulation.step (command application, divergence checks, mj_step);
    tick_us_per_step adds the set_command calls (the room's whole tick);
    snapshot_us is building one Snapshot at the end of the run (see `snapshot_s`).
    """
    slots = layout(w, scenario, n)
    warmup += max(s.delay for s in slots)
    groups = {s.entry.player_id: (s.entry.player_id - 1) // 2 for s in slots}
    sim = build_room(slots, w.scripts, w.h, configure)
    run_ticks(sim, slots, w.scripts, warmup)
    before = step_parts_s(sim.data)
    t = run_ticks(sim, slots, w.scripts, steps, groups=groups, start=warmup)
    after = step_parts_s(sim.data)
    step_s, tick_s = float(np.mean(t.step_s)), float(np.mean(t.tick_s))
    out: dict[str, Any] = {
        "scenario": scenario,
        "avatars": n,
        "us_per_step": 1e6 * step_s,
        "realtime_factor": w.h / step_s,
        "lateness_ms": None,
        "timestep": w.h,
        "steps": steps,
        "step_ms": ms_summary(t.step_s),
        "step_cpu_us": 1e6 * t.step_cpu_s / steps,
        "set_command_us": 1e6 * float(np.mean(t.send_s)),
        "tick_us_per_step": 1e6 * tick_s,
        "tick_realtime_factor": w.h / tick_s,
        "contacts_mean": float(np.mean(t.ncon)),
        "contacts_max": int(np.max(t.ncon)),
        "resets": t.resets,
        "snapshot_us": 1e6 * snapshot_s(sim),
        "step_parts_us": {k: 1e6 * (after[k] - before[k]) / steps for k in after},
        "solver_iterations_mean": float(np.mean(t.solver_iterations)),
    }
    if scenario == "pairs":
        out["cross_pair_contacts"] = t.cross
    if paced_too:
        sim = build_room(slots, w.scripts, w.h, configure)
        run_ticks(sim, slots, w.scripts, warmup)
        k = [warmup]

        def tick() -> None:
            send(sim, slots, w.scripts, k[0])
            k[0] += 1
            sim.step()

        ticks = paced(tick, steps, w.h)
        out["lateness_ms"] = ms_summary(lateness(ticks))
        out["paced_tick_us_per_step"] = 1e6 * float(np.mean([t.end - t.stepped for t in ticks]))
        out["paced_resets"] = sum(sim.resets.values())
    return out


def snapshot_s(sim: MainSimulation, repeats: int = 20) -> float:
    """Median time [s] to build the room's Snapshot message at its current state: what
    the room's tick thread pays every 1/snapshot_rate s (no encoding: that is the
    network side's)."""
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        build_snapshot(sim, [], [])
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def record_path(
    avatar: AvatarModel, players: int = RECORD_PLAYERS, ticks: int = RECORD_TICKS
) -> dict[str, Any]:
    """What the room's tick pays per player for its records, the step aside.

    A Room (not started: this thread plays the record part of its tick) with
    `players` full-mode players whose clients keep 20 steps ahead in batches of
    10, so that the jitter buffers are in steady playout; the tick's record path
    (`records.apply_records`: jitter buffer pop, clamps, set_command) is timed
    alone, tick by tick.
    """
    room = Room("bench-records", Scene("bench"))

    async def join_all() -> list[Any]:
        return [await room.join(f"p{k}", avatar, Method.PLIANT, "full") for k in range(players)]

    joined = asyncio.run(join_all())
    targets = np.zeros((10, avatar.nv))
    batch = Upstream(0, targets, np.ones(10), np.zeros_like(targets))
    sent, now, total, timed = 0, 0.0, 0.0, 0
    first = room.sim.tick
    for k in range(first, first + ticks):
        while sent <= k + 20:
            msg = replace(batch, first_step=sent)
            for p in joined:
                room.push(p.player_id, msg, now)
            sent += 10
        t0 = time.perf_counter()
        apply_records(room.sim, joined, k, now)  # the tick's record path
        if k - first >= ticks // 3:  # after the buffers settled
            total += time.perf_counter() - t0
            timed += 1
        now += room.config.timestep
    playing = sum(p.status is PlayoutStatus.PLAYING for p in joined)
    return {
        "players": players,
        "us_per_tick": 1e6 * total / timed,
        "us_per_player": 1e6 * total / timed / players,
        "playing": playing,
    }
