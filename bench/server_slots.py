"""A measured prototype: joins that write an avatar into a sleeping slot, not a recompile.

Not the room's join path (that still recompiles the room, `MainSimulation.plan`
and `swap`): what it would cost to compile a room once with empty slots of the
default avatar, asleep (`mjENBL_SLEEP`, the slot's tree policy `init`) and
collision-free (contype and conaffinity 0), and let a join write its avatar
into one (`write_slot`).

A join here compiles the joiner alone (a room of one at its placement: the
part that runs off the tick thread, releasing the GIL) and then, on the tick
thread, copies that room's rows into the slot's: every float field of its
bodies, joints, DoFs, geoms and actuators (positions, masses, inertias, sizes,
gains, ranges, margins, and the derived constants the compiler's
`mj_setConst` gave them: subtree masses, inverse weights, actuator lengths),
then its collision types, its tree's sleep policy (`never`: an actuated avatar
must not fall asleep) and its rest state, which wakes the tree. `mj_setConst`
itself is not called on the room: it recomputes every tree (about 155 ms for
12 avatars and 12 slots on this machine) and wakes all of them; the derived
constants of a tree depend on that tree alone, and the lone room already has
them (`stat.meaninertia`, a room-wide average, is left as it was).

`slots` (JSON "slots") measures: the tick with N avatars in pairs today
(islands off, no slots), with islands on (sleep needs them), and with S empty
slots asleep beside them, interleaved; the tick-thread cost of a slot join
(`join_tick_us`) against today's swap; and that the joiner is the same
avatar as a recompile would give (`fields_max_rel_diff`, and its pose after
`CHECK_STEPS` steps of the same commands in both rooms).
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import replace
from typing import Any

import mujoco
import numpy as np

from pliant.bench.server_rooms import _Bench
from pliant.bench.server_workload import Slot, Workload, build_room, pairs_layout, send
from pliant.server.simulation import MainSimulation, _root_slides_of
from pliant.shared.config import Method
from pliant.shared.room.model import AvatarEntry, AvatarIndex, Placement, RoomModel, compile_room

SLOT_BASE = 12  # avatars in the room (pairs)
SLOT_COUNTS = (12, 20)  # empty slots beside them
SLOT_TICKS = 250  # ticks per timed block
SLOT_REPEATS = 4  # interleaved blocks per configuration
SLOT_JOINS = 5
CHECK_STEPS = 200
SLOT_ID0 = 1000  # player ids of the empty slots
PARK = (200.0, 200.0, 3.0)  # [m] where empty slots wait: x0, y, spacing along x

#: Which rows of a model's arrays belong to which kind of element: (prefix, count).
_KINDS = (
    ("body_", "nbody"),
    ("jnt_", "njnt"),
    ("dof_", "nv"),
    ("geom_", "ngeom"),
    ("actuator_", "nu"),
)


def _rows(idx: AvatarIndex, m: mujoco.MjModel) -> dict[str, slice]:
    j0 = int(m.dof_jntid[idx.dofs.start])
    return {
        "body_": idx.bodies,
        "jnt_": slice(j0, j0 + (idx.dofs.stop - idx.dofs.start)),
        "dof_": idx.dofs,
        "geom_": idx.geoms,
        "actuator_": idx.act,
    }


_fields: list[tuple[str, str]] = []


def _float_fields(m: mujoco.MjModel) -> list[tuple[str, str]]:
    """(prefix, field) of every float array of bodies, joints, DoFs, geoms, actuators
    (looked up once: about 4 ms, too long for a tick)."""
    if not _fields:
        _fields.extend(_find_float_fields(m))
    return _fields


def _find_float_fields(m: mujoco.MjModel) -> list[tuple[str, str]]:
    out = []
    for prefix, count in _KINDS:
        n = int(getattr(m, count))
        for name in dir(m):
            if not name.startswith(prefix):
                continue
            a = getattr(m, name)
            if isinstance(a, np.ndarray) and a.dtype == np.float64 and a.shape[:1] == (n,):
                out.append((prefix, name))
    return out


def same_topology(m: mujoco.MjModel, a: AvatarIndex, lm: mujoco.MjModel, b: AvatarIndex) -> bool:
    """Whether avatar `b` of model `lm` has the bodies, joints, geoms and actuators of slot
    `a` of `m` (else a join must recompile)."""
    ra, rb = _rows(a, m), _rows(b, lm)
    for prefix, fields in (
        ("body_", ("body_jntnum", "body_geomnum", "body_dofnum")),
        ("jnt_", ("jnt_type",)),
        ("geom_", ("geom_type",)),
        ("actuator_", ("actuator_trntype", "actuator_dyntype", "actuator_gaintype")),
    ):
        for f in fields:
            x, y = getattr(m, f)[ra[prefix]], getattr(lm, f)[rb[prefix]]
            if x.shape != y.shape or not np.array_equal(x, y):
                return False
    # parents within the avatar (the root's is the world: its id differs)
    pa = m.body_parentid[a.bodies][1:] - a.bodies.start
    pb = lm.body_parentid[b.bodies][1:] - b.bodies.start
    return bool(np.array_equal(pa, pb))


def write_slot(
    sim: MainSimulation, slot: AvatarIndex, lone: RoomModel, entry: AvatarEntry
) -> AvatarIndex:
    """Put `entry`'s avatar (compiled alone in `lone`) into the empty `slot` of the
    running room, in place (on the tick thread). -> its index in the room."""
    m, d, lm = sim.model, sim.data, lone.model
    src = lone.avatars[entry.player_id]
    ra, rb = _rows(slot, m), _rows(src, lm)
    for prefix, name in _float_fields(m):
        getattr(m, name)[ra[prefix]] = getattr(lm, name)[rb[prefix]]
    for name in ("geom_contype", "geom_conaffinity"):
        getattr(m, name)[slot.geoms] = getattr(lm, name)[src.geoms]
    m.tree_sleep_policy[m.body_treeid[slot.bodies.start]] = int(mujoco.mjtSleepPolicy.mjSLEEP_NEVER)
    rest = entry.avatar.rest_qpos()
    d.qpos[slot.qpos] = rest  # writing a sleeping tree's state wakes it
    d.qvel[slot.dofs] = 0.0
    d.qacc_warmstart[slot.dofs] = 0.0
    d.ctrl[slot.act] = rest
    d.qfrc_applied[slot.dofs] = 0.0
    idx = replace(slot, entry=entry, kp=src.kp, kv=src.kv)
    gp = sim.room.geom_player.copy()
    gp[slot.geoms] = entry.player_id
    avatars = {**sim.room.avatars, entry.player_id: idx}
    sim.room = replace(sim.room, avatars=avatars, geom_player=gp)
    sim._roots = _root_slides_of(sim.room)
    mujoco.mj_kinematics(m, d)
    return idx


def slot_room(w: Workload, base: int, empty: int, sleep: bool = True) -> tuple[_Bench, list[Any]]:
    """A room of `base` avatars in pairs, islands on, with `empty` slots of the default
    avatar parked collision-free (asleep with `sleep`). -> the bench room, the slots."""
    slots = pairs_layout(w.avatar, base, w.kinds, w.h)
    sim = build_room(slots, w.scripts, w.h)
    x0, y, dx = PARK
    parked = [
        AvatarEntry(SLOT_ID0 + i, w.avatar, Method.PLIANT, Placement(x0 + dx * i, y, 0.0))
        for i in range(empty)
    ]
    if parked:
        sim.swap(sim.plan(add=parked))
    m = sim.model
    m.opt.disableflags &= ~int(mujoco.mjtDisableBit.mjDSBL_ISLAND)
    if sleep:
        m.opt.enableflags |= int(mujoco.mjtEnableBit.mjENBL_SLEEP)
    free = []
    for e in parked:
        idx = sim.room.avatars[e.player_id]
        m.geom_contype[idx.geoms] = 0
        m.geom_conaffinity[idx.geoms] = 0
        policy = (
            mujoco.mjtSleepPolicy.mjSLEEP_INIT if sleep else mujoco.mjtSleepPolicy.mjSLEEP_NEVER
        )
        m.tree_sleep_policy[m.body_treeid[idx.bodies.start]] = int(policy)
        free.append(idx)
    old, d = sim.data, mujoco.MjData(m)  # sleep is set up when the data is made
    for f in ("qpos", "qvel", "ctrl", "qacc_warmstart"):
        getattr(d, f)[:] = getattr(old, f)
    d.time = old.time
    for idx in free:
        d.qpos[idx.qpos] = w.avatar.rest_qpos()
        d.ctrl[idx.act] = w.avatar.rest_qpos()
    occupied = {k: v for k, v in sim.room.avatars.items() if k < SLOT_ID0}
    gp = np.where(sim.room.geom_player >= SLOT_ID0, -1, sim.room.geom_player)
    sim.room = replace(sim.room, avatars=occupied, geom_player=gp, data=d)
    sim.data = d
    sim._roots = _root_slides_of(sim.room)
    mujoco.mj_forward(m, d)
    return _Bench(sim, w, slots, 0), free


def _time(b: _Bench, ticks: int) -> float:
    t0 = time.perf_counter()
    for _ in range(ticks):
        b.tick()
    return (time.perf_counter() - t0) / ticks


def step_cost(
    w: Workload, base: int, counts: Sequence[int], ticks: int, repeats: int
) -> list[dict[str, Any]]:
    """Today's room, islands on, and sleeping slots beside it: ticks interleaved."""
    today = _Bench(build_room(pairs_layout(w.avatar, base, w.kinds, w.h), w.scripts, w.h), w, [], 0)
    today.slots = pairs_layout(w.avatar, base, w.kinds, w.h)
    configs: list[tuple[str, int, _Bench]] = [("islands off, no slots (today)", 0, today)]
    configs.append(("islands on, no slots", 0, slot_room(w, base, 0)[0]))
    for s in counts:
        configs.append((f"islands on, {s} slots asleep", s, slot_room(w, base, s)[0]))
    for _, _, b in configs:
        for _ in range(100):  # past every pair's stagger and the slots' fall asleep
            b.tick()
    times: list[list[float]] = [[] for _ in configs]
    for _ in range(repeats):
        for i, (_, _, b) in enumerate(configs):
            times[i].append(_time(b, ticks))
    base_t = np.array(times[0])
    out = []
    for (name, s, b), t in zip(configs, times, strict=True):
        r = np.array(t) / base_t
        out.append(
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
    return out


def join_cost(w: Workload, base: int, joins: int) -> dict[str, Any]:
    """A slot join's two parts (the joiner compiled alone; the write on the tick thread)
    against today's (the room recompiled; the swap), in rooms of `base` + 1."""
    pid = SLOT_ID0 + 500
    joiner = pairs_layout(w.avatar, base + 1, w.kinds, w.h)[base].entry
    lone_ms, write_us, plan_ms, swap_us = [], [], [], []
    for k in range(joins):
        e = replace(joiner, player_id=pid + k)
        b, free = slot_room(w, base, joins)
        t0 = time.perf_counter()
        lone = compile_room(b.sim.scene, [e], w.h)
        t1 = time.perf_counter()
        write_slot(b.sim, free[k], lone, e)
        t2 = time.perf_counter()
        lone_ms.append(1e3 * (t1 - t0))
        write_us.append(1e6 * (t2 - t1))
        sim = build_room(pairs_layout(w.avatar, base, w.kinds, w.h), w.scripts, w.h)
        t0 = time.perf_counter()
        planned = sim.plan(add=[e])
        t1 = time.perf_counter()
        sim.swap(planned)
        t2 = time.perf_counter()
        plan_ms.append(1e3 * (t1 - t0))
        swap_us.append(1e6 * (t2 - t1))
    return {
        "join_tick_us": {"mean": float(np.mean(write_us)), "max": float(np.max(write_us))},
        "lone_compile_ms": {"mean": float(np.mean(lone_ms)), "max": float(np.max(lone_ms))},
        "today_swap_us": {"mean": float(np.mean(swap_us)), "max": float(np.max(swap_us))},
        "today_plan_ms": {"mean": float(np.mean(plan_ms)), "max": float(np.max(plan_ms))},
    }


def check(w: Workload, base: int, steps: int = CHECK_STEPS) -> dict[str, Any]:
    """The joiner written into a slot against the same joiner recompiled into the room:
    its model rows, and its pose after `steps` ticks of the same commands."""
    lay = pairs_layout(w.avatar, base + 1, w.kinds, w.h)
    joiner = Slot(lay[base].entry, "stance")
    b, free = slot_room(w, base, 2)
    lone = compile_room(b.sim.scene, [joiner.entry], w.h)
    slot_idx = free[0]
    topo = same_topology(b.sim.model, slot_idx, lone.model, lone.avatars[joiner.entry.player_id])
    idx = write_slot(b.sim, slot_idx, lone, joiner.entry)
    b.sim.reset_avatar(joiner.entry.player_id, w.scripts["stance"].qpos0)
    ref = build_room(lay, w.scripts, w.h)
    ri = ref.room.avatars[joiner.entry.player_id]
    diff = 0.0
    for prefix, name in _float_fields(ref.model):
        x = getattr(b.sim.model, name)[_rows(idx, b.sim.model)[prefix]]
        y = getattr(ref.model, name)[_rows(ri, ref.model)[prefix]]
        if name == "geom_rgba":  # the palette colour goes by join order
            continue
        rel = np.abs(x - y) / np.maximum(np.abs(y), 1.0)
        diff = max(diff, float(rel.max(initial=0.0)))
    for k in range(steps):
        send(b.sim, [joiner], w.scripts, k)
        b.sim.step()
        send(ref, [joiner], w.scripts, k)
        ref.step()
    awake = int(b.sim.data.tree_asleep[b.sim.model.body_treeid[idx.bodies.start]] < 0)
    q = np.abs(b.sim.qpos(joiner.entry.player_id) - ref.qpos(joiner.entry.player_id))
    return {
        "same_topology": topo,
        "fields_max_rel_diff": diff,
        "qpos_max_abs_diff_after_steps": float(q.max()),
        "steps": steps,
        "joiner_awake": bool(awake),
    }


def slots(
    w: Workload,
    base: int = SLOT_BASE,
    counts: Sequence[int] = SLOT_COUNTS,
    ticks: int = SLOT_TICKS,
    repeats: int = SLOT_REPEATS,
    joins: int = SLOT_JOINS,
) -> dict[str, Any]:
    """The prototype's figures (see the module)."""
    return {
        "room_avatars": base,
        "step": step_cost(w, base, counts, ticks, repeats),
        "join": join_cost(w, base, joins),
        "check": check(w, base),
    }
