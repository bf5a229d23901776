"""What empty avatar slots cost a room's step (JSON "slots").

A room compiled with avatar slots (`MainSimulation`'s `slots`, see
`pliant.shared.room.slots`) writes joins and leaves in place instead of
recompiling (the joins themselves: `server_joins`, "joins_slots"). Its empty
slots are asleep and collision-free, but present: kinematics, the broadphase,
actuation and constraint assembly still run over every body, and sleep needs
islands, which today's rooms turn off (`SolverSettings.islands`). `slots`
times the tick (`_Bench.tick` of `server_rooms`: records, step, snapshots) of
a room of `base` avatars in pairs: today's (islands off, no slots), islands on
alone, and with S empty slots beside the avatars, blocks of `ticks` ticks
interleaved `repeats` times; `ratio_to_today` is each block's time over
today's block of the same round (median, and the range over rounds).
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import Any

import mujoco
import numpy as np

from pliant.bench.server_rooms import _Bench
from pliant.bench.server_workload import Workload, build_room, pairs_layout
from pliant.shared.room.model import RoomModel

SLOT_BASE = 12  # avatars in the room (pairs)
SLOT_COUNTS = (12, 20)  # empty slots beside them
SLOT_TICKS = 250  # ticks per timed block
SLOT_REPEATS = 4  # interleaved blocks per configuration
SETTLE_TICKS = 100  # untimed first (the slots fall asleep within mjMINAWAKE steps)


def _islands_on(room: RoomModel) -> None:
    room.model.opt.disableflags &= ~int(mujoco.mjtDisableBit.mjDSBL_ISLAND)


def _time(b: _Bench, ticks: int) -> float:
    t0 = time.perf_counter()
    for _ in range(ticks):
        b.tick()
    return (time.perf_counter() - t0) / ticks


def slots(
    w: Workload,
    base: int = SLOT_BASE,
    counts: Sequence[int] = SLOT_COUNTS,
    ticks: int = SLOT_TICKS,
    repeats: int = SLOT_REPEATS,
) -> dict[str, Any]:
    """Today's room, islands on, and empty slots beside it: interleaved ticks."""
    lay = pairs_layout(w.avatar, base, w.kinds, w.h)
    configs: list[tuple[str, int, _Bench]] = [
        ("islands off, no slots (today)", 0, _Bench(build_room(lay, w.scripts, w.h), w, lay, 0)),
        (
            "islands on, no slots",
            0,
            _Bench(build_room(lay, w.scripts, w.h, _islands_on), w, lay, 0),
        ),
    ]
    for s in counts:
        sim = build_room(lay, w.scripts, w.h, avatar_slots=base + s)
        configs.append((f"islands on, {s} slots asleep", s, _Bench(sim, w, lay, 0)))
    for _, _, b in configs:
        for _ in range(SETTLE_TICKS):
            b.tick()
    times: list[list[float]] = [[] for _ in configs]
    for _ in range(repeats):
        for i, (_, _, b) in enumerate(configs):
            times[i].append(_time(b, ticks))
    today = np.array(times[0])
    step = []
    for (name, s, b), t in zip(configs, times, strict=True):
        r = np.array(t) / today
        step.append(
            {
                "config": name,
                "empty_slots": s,
                "tick_us": 1e6 * float(np.median(t)),
                "ratio_to_today": float(np.median(r)),
                "ratio_range": [float(r.min()), float(r.max())],
                "trees_awake": int(b.sim.data.ntree_awake),
                "trees": int(b.sim.model.ntree),
            }
        )
    return {"room_avatars": base, "ticks": ticks, "repeats": repeats, "step": step}
