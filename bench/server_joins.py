"""Joins and leaves in a running room: how late they make its ticks.

`joins` drives the server's own `Room` (its physics thread, jitter buffers,
background compiles and swaps; no network: the bench's clients push their
recorded commands as Upstream batches from the asyncio side, as sessions
do) and sees its ticks through the room ticker's hooks. `JOIN_EVENTS`
players join and leave a room of `JOIN_ROOM`; then the same room runs as
long again with nobody joining (the control); then the floor: the same
`Ticker` on the same schedule with nothing to do (this machine is shared:
the room alone has stalls of its own, and so has a loop that does nothing).

Figures (JSON "joins"): `max_lateness_steps`, the worst tick lateness in
steps over the joins; `control_max_lateness_steps` the same for the room
alone; `ticks_late_over_one_step` and its control; `late_causes`, what came
before each tick more than a step late; `floor_*`, the empty loop's;
`join_tick_us`, what installing a change costs the tick thread (its tick's time
before the step), `swap_step_us`, the step of that tick (the first on the new
model and data), and `swap_after_tick_us`, the room's after_tick hooks on that
tick, each beside its median away from swaps.
"""

from __future__ import annotations

import asyncio
import gc
import threading
import time
from typing import Any

import numpy as np
import numpy.typing as npt

from pliant.bench.server_steps import lateness, ms_summary, paced
from pliant.bench.server_workload import BATCH, Slot, Workload, pairs_layout, upstream
from pliant.server.config import RoomConfig
from pliant.server.room import Room
from pliant.server.ticker import Tick
from pliant.shared.config import Method
from pliant.shared.room.scene import Scene

Array = npt.NDArray[np.float64]

JOIN_ROOM = 12  # avatars in the room while players join and leave
JOIN_EVENTS = 10
JOIN_HOLD_S = 0.25  # [s] a joiner stays, and the pause after it leaves
SWAP_TICKS = 5  # ticks from a swap on that count as made late by it (joins report)
ROOM_FEED_AHEAD = 20  # [steps] a bench client's records run this far ahead of its clock
ROOM_FEED_PERIOD_S = 0.005  # how often the bench clients look whether a batch is due
ROOM_SETTLE_S = 1.0  # [s] before timing: every jitter buffer settles on its lag


def late_causes(late: Array, work: Array, h: float) -> dict[str, int]:
    """Why each tick more than one step late was late, from the tick before it.

    late[k]: tick k's start minus its deadline [s]; work[k]: how long tick k ran
    [s]; consecutive ticks of one paced run. The tick before a late one was
    already more than a step late ("catching_up": the same delay, still being
    made up), or ran past this tick's deadline ("long_tick": its own work, or the
    machine taking its core while it ran), or ended in time, slept, and woke too
    late ("late_wake": the OS or the machine). The first tick has no tick before
    it and is not counted.
    """
    causes = {"catching_up": 0, "long_tick": 0, "late_wake": 0}
    for k in np.flatnonzero(late > h):
        if k == 0:
            continue
        if late[k - 1] > h:
            causes["catching_up"] += 1
        elif late[k - 1] + work[k - 1] > h:
            causes["long_tick"] += 1
        else:
            causes["late_wake"] += 1
    return causes


def floor(steps: int, h: float) -> Array:
    """The machine's floor: `steps` ticks of the room's schedule (its Ticker, on a thread
    set up as a physics thread) that do no work. -> the lateness of every tick [s]."""
    return lateness(paced(lambda: None, steps, h))


def joins(
    w: Workload,
    base: int = JOIN_ROOM,
    events: int = JOIN_EVENTS,
    hold_s: float = JOIN_HOLD_S,
    avatar_slots: int = 0,
) -> dict[str, Any]:
    """Players join and leave a running `Room`, the server's own (no network).

    avatar_slots: the room's empty avatar slots (`Room`'s `avatar_slots`; 0: every
    join and leave recompiles the room, as the server's rooms do by default).

    The room holds `base` players in `pairs` whose clients send their recorded
    commands as Upstream batches (BATCH records, ROOM_FEED_AHEAD steps ahead of
    their own clocks) from the asyncio side, as sessions do; the room's physics
    thread plays them through the jitter buffers. `events` times a player joins
    (`Room.join`: the compile on the background thread, the swap at a tick
    boundary), sends the stance for hold_s and leaves (`Room.leave`), hold_s before
    the next one. Every tick from just before the first join until 0.1 s after the
    last leave counts (the room ticker's `after_tick` hook); then the same room runs as long
    again with nobody joining (the control), then the floor.
    """
    h = w.h
    slots = pairs_layout(w.avatar, base + 1, w.kinds, h)
    joiner = Slot(slots[base].entry, "stance")
    slots = slots[:base]
    spawns = [s.entry.placement for s in slots] + [joiner.entry.placement]
    room = Room(
        "bench-joins",
        Scene("bench"),
        RoomConfig(timestep=h),
        spawns=spawns,
        avatar_slots=avatar_slots,
    )
    ticks: list[Tick] = []
    swaps: list[int] = []  # indices of the ticks that installed a membership change
    recording = threading.Event()
    model = [room.sim.room]

    recompiles = 0  # swaps that installed a new MjModel (not a slot written in place)

    def swapped(index: int) -> None:  # after the room's own before_tick: its swaps made
        nonlocal recompiles
        if room.sim.room is not model[0]:
            if recording.is_set() and room.sim.model is not model[0].model:
                recompiles += 1
            model[0] = room.sim.room
            swaps.append(index)

    after: dict[int, float] = {}  # tick index -> the room's after_tick hooks' time [s]

    def on_tick(t: Tick) -> None:  # after the room's own after_tick hooks
        if recording.is_set():
            ticks.append(t)
            after[t.index] = time.monotonic() - t.end  # the room's clock

    room.ticker.before_tick.add(swapped)
    room.ticker.after_tick.add(on_tick)
    join_s: list[float] = []
    window = [0, 0]  # ticks recorded: [joins, joins + control]

    async def scenario() -> None:
        clients: dict[int, tuple[Slot, float, list[int]]] = {}  # id -> slot, t0, [sent]

        def add(player_id: int, slot: Slot) -> None:
            clients[player_id] = (slot, time.monotonic(), [0])

        async def feed() -> None:
            while True:
                now = time.monotonic()
                for pid, (slot, t0, sent) in list(clients.items()):
                    due = int((now - t0) / h) + ROOM_FEED_AHEAD
                    while sent[0] + BATCH <= due:
                        room.push(pid, upstream(slot, w.scripts, sent[0]), time.monotonic())
                        sent[0] += BATCH
                await asyncio.sleep(ROOM_FEED_PERIOD_S)

        gc.collect()  # not while the room runs: a full collection holds the GIL 10+ ms
        room.start()
        feeder = asyncio.create_task(feed())
        try:
            for k, slot in enumerate(slots):
                p = await room.join(f"p{k}", w.avatar, Method.PLIANT, "full")
                add(p.player_id, slot)
            await asyncio.sleep(ROOM_SETTLE_S)
            recording.set()
            for k in range(events):
                t0 = time.perf_counter()
                p = await room.join(f"joiner{k}", w.avatar, Method.PLIANT, "full")
                join_s.append(time.perf_counter() - t0)
                add(p.player_id, joiner)
                await asyncio.sleep(hold_s)
                del clients[p.player_id]
                t0 = time.perf_counter()
                await room.leave(p.player_id)
                join_s.append(time.perf_counter() - t0)
                await asyncio.sleep(hold_s if k < events - 1 else 0.1)
            window[0] = len(ticks)
            while len(ticks) < 2 * window[0]:  # the control: as long again, nobody joining
                await asyncio.sleep(0.05)
            recording.clear()
            window[1] = len(ticks)
        finally:
            feeder.cancel()
            room.stop()

    asyncio.run(scenario())
    joins_t, control_t = ticks[: window[0]], ticks[window[0] : window[1]]
    lat, c_lat = lateness(joins_t), lateness(control_t)
    work = np.array([t.seconds for t in joins_t])
    c_work = np.array([t.seconds for t in control_t])
    empty = floor(len(joins_t), h)
    near = {t + d for t in swaps for d in range(SWAP_TICKS)}
    other = [t.lateness for t in joins_t if t.index not in near] or [0.0]
    by_index = {t.index: t for t in ticks}
    # the time the swap's tick spent before its step: installing the new model
    swap_s = [by_index[i].stepped - by_index[i].start for i in swaps if i in by_index]
    # and its step (records, mj_step on the new data, a snapshot if due) against the
    # median step of the ticks away from swaps: what the fresh model costs the first step
    swap_step_s = [by_index[i].end - by_index[i].stepped for i in swaps if i in by_index]
    step_s = [t.end - t.stepped for t in joins_t if t.index not in near] or [0.0]
    # and what the room's after_tick hooks took on that tick (its metrics; on this branch
    # also the swap's notifications and hand-off of the old model), against the median
    swap_after_s = [after[i] for i in swaps if i in after]
    after_s = [after[t.index] for t in joins_t if t.index not in near] or [0.0]
    return {
        "driver": "room",
        "max_lateness_steps": float(lat.max()) / h,
        "max_lateness_steps_away_from_swaps": max(other) / h,
        "control_max_lateness_steps": float(c_lat.max()) / h,
        "ticks_late_over_one_step": int((lat > h).sum()),
        # of those, the ones within SWAP_TICKS of a swap (the rest: the compile sharing the
        # machine, and the machine)
        "ticks_late_over_one_step_near_swaps": sum(
            1 for t in joins_t if t.index in near and t.lateness > h
        ),
        "control_ticks_late_over_one_step": int((c_lat > h).sum()),
        "late_causes": late_causes(lat, work, h),
        "control_late_causes": late_causes(c_lat, c_work, h),
        "longest_tick_ms": 1e3 * float(work.max()),
        "control_longest_tick_ms": 1e3 * float(c_work.max()),
        "median_tick_ms": 1e3 * float(np.median(work)),
        "floor_max_lateness_steps": float(empty.max()) / h,
        "floor_ticks_late_over_one_step": int((empty > h).sum()),
        "floor_lateness_ms": ms_summary(empty),
        "timed_ticks": len(joins_t),
        "lateness_ms": ms_summary(lat),
        "control_lateness_ms": ms_summary(c_lat),
        "room_avatars": base,
        "joins": events,
        "leaves": events,
        "join_ms": {"mean": 1e3 * float(np.mean(join_s)), "max": 1e3 * max(join_s)},
        "swap_ms": {"mean": 1e3 * float(np.mean(swap_s)), "max": 1e3 * max(swap_s)},
        # what a join or leave costs the tick thread: its tick's time before the step
        "join_tick_us": {"mean": 1e6 * float(np.mean(swap_s)), "max": 1e6 * max(swap_s)},
        "swap_step_us": {
            "mean": 1e6 * float(np.mean(swap_step_s)),
            "max": 1e6 * max(swap_step_s),
            "median_away_from_swaps": 1e6 * float(np.median(step_s)),
        },
        "swap_after_tick_us": {
            "mean": 1e6 * float(np.mean(swap_after_s)),
            "max": 1e6 * max(swap_after_s),
            "median_away_from_swaps": 1e6 * float(np.median(after_s)),
        },
        "avatar_slots": avatar_slots,
        "recompiles": recompiles,
        "ticks": len(ticks),
        "resets": sum(room.sim.resets.values()),
        "physics_realtime": bool(room.metrics.physics_realtime),
    }
