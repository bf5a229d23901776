"""Avatar slots: a room compiled once with room for more avatars, joins written in place.

A room compiled with empty slots (`compile_room(..., empty=...)`, `parked`)
holds avatars of the default topology parked far outside the play area, each
collision-free (contype and conaffinity 0) and asleep (`mjENBL_SLEEP`, the tree
policy `init`; sleep needs islands, so such a room solves islands apart). A
join whose avatar has a slot's topology (`same_topology`) is compiled alone,
in a room of one at its placement, off the tick thread, and then written into
the slot (`prepare` off the tick thread, `apply` on it): every float field of its bodies,
joints, DoFs, geoms and actuators (positions, masses, inertias, sizes, gains,
ranges, margins, and the derived constants that the compiler's `mj_setConst`
gave them: subtree masses, inverse weights, actuator lengths), its collision
types, its tree's sleep policy and its rest state. A leave writes the parked
slot back the same way (policy `allowed`: at rest, the tree falls asleep again
within `mujoco.mjMINAWAKE` steps).

`mj_setConst` is not called on the room: it recomputes every tree (about 155 ms
for 12 avatars and 12 slots, `pliant bench server`, "slots") and wakes all of
them. A tree's derived constants depend on that tree alone, and the room of
one has them; `stat.meaninertia`, a room-wide average, keeps its compiled value.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

#: Player ids of empty slots (their entries' names are p{id}/...): far above any
#: player's, never in `RoomModel.avatars`.
SLOT_ID0 = 1 << 40
#: [m] where empty slot k waits: (PARK_X + PARK_DX * k, PARK_Y), far from any play
#: space and from each other, inside MAX_ROOT_TRAVEL of nothing (roots are slides
#: relative to this placement).
PARK_X, PARK_Y, PARK_DX = 300.0, 300.0, 3.0

#: Rows of a model's arrays by kind of element: (field prefix, size attribute).
_KINDS = (
    ("body_", "nbody"),
    ("jnt_", "njnt"),
    ("dof_", "nv"),
    ("geom_", "ngeom"),
    ("actuator_", "nu"),
)
_fields: list[tuple[str, str]] = []


@dataclass(frozen=True)
class SlotRows:
    """Where one avatar's elements sit in a compiled model (row ranges)."""

    bodies: slice
    joints: slice
    dofs: slice
    geoms: slice
    actuators: slice
    qpos: slice

    def of(self, prefix: str) -> slice:
        return {
            "body_": self.bodies,
            "jnt_": self.joints,
            "dof_": self.dofs,
            "geom_": self.geoms,
            "actuator_": self.actuators,
        }[prefix]


def rows(
    m: mujoco.MjModel, bodies: slice, dofs: slice, geoms: slice, act: slice, qpos: slice
) -> SlotRows:
    """An avatar's rows (every joint scalar: one joint per DoF)."""
    j0 = int(m.dof_jntid[dofs.start])
    return SlotRows(bodies, slice(j0, j0 + dofs.stop - dofs.start), dofs, geoms, act, qpos)


def float_fields(m: mujoco.MjModel) -> list[tuple[str, str]]:
    """(prefix, name) of every float array of bodies, joints, DoFs, geoms and actuators
    (looked up once: about 4 ms, too long for a tick)."""
    if not _fields:
        found = []
        for prefix, count in _KINDS:
            n = int(getattr(m, count))
            for name in dir(m):
                a = getattr(m, name) if name.startswith(prefix) else None
                if isinstance(a, np.ndarray) and a.dtype == np.float64 and a.shape[:1] == (n,):
                    found.append((prefix, name))
        _fields[:] = found  # one assignment: threads that raced find the same list
    return _fields


def park_place(k: int) -> tuple[float, float]:
    """Where empty slot k waits (x, y) [m]."""
    return PARK_X + PARK_DX * k, PARK_Y


def same_topology(m: mujoco.MjModel, a: SlotRows, lm: mujoco.MjModel, b: SlotRows) -> bool:
    """Whether the avatar at rows `b` of `lm` has the bodies, joints, geoms and actuators
    of slot `a` of `m` (if not, a join must recompile the room)."""
    for prefix, names in (
        ("body_", ("body_jntnum", "body_geomnum", "body_dofnum")),
        ("jnt_", ("jnt_type",)),
        ("geom_", ("geom_type",)),
        ("actuator_", ("actuator_trntype", "actuator_dyntype", "actuator_gaintype")),
    ):
        for name in names:
            x, y = getattr(m, name)[a.of(prefix)], getattr(lm, name)[b.of(prefix)]
            if x.shape != y.shape or not np.array_equal(x, y):
                return False
    # parents within the avatar (the root's is the world: its id is not an offset)
    pa = m.body_parentid[a.bodies][1:] - a.bodies.start
    pb = lm.body_parentid[b.bodies][1:] - b.bodies.start
    return pa.shape == pb.shape and bool(np.array_equal(pa, pb))


def park(m: mujoco.MjModel, a: SlotRows) -> None:
    """Make slot `a` of a compiled (not yet running) model empty: no collisions, asleep
    from the start (its data made after this)."""
    m.geom_contype[a.geoms] = 0
    m.geom_conaffinity[a.geoms] = 0
    m.tree_sleep_policy[m.body_treeid[a.bodies.start]] = int(mujoco.mjtSleepPolicy.mjSLEEP_INIT)


@dataclass(frozen=True)
class SlotWrite:
    """What a join or leave writes into a slot, prepared off the tick thread (`prepare`):
    views of the running model's arrays and the values for the slot's rows."""

    rows: SlotRows
    fields: tuple[tuple[np.ndarray, slice, np.ndarray], ...]  # (model array, rows, values)
    contype: np.ndarray
    conaffinity: np.ndarray
    tree: int
    policy: int
    rest: np.ndarray  # (nq,) the pose it starts at


def prepare(
    m: mujoco.MjModel,
    a: SlotRows,
    lm: mujoco.MjModel,
    b: SlotRows,
    rest: np.ndarray,
    *,
    empty: bool,
) -> SlotWrite:
    """The write of the avatar at rows `b` of `lm` (compiled alone) into slot `a` of the
    running model `m` (read only here: call it off the tick thread). empty: it is a
    parked slot (collision-free, allowed to fall asleep), else a player's avatar (never
    asleep: an actuated avatar must follow its commands)."""
    fields = tuple(
        (getattr(m, name), a.of(prefix), getattr(lm, name)[b.of(prefix)].copy())
        for prefix, name in float_fields(m)
    )
    if empty:
        contype = np.zeros(a.geoms.stop - a.geoms.start, dtype=m.geom_contype.dtype)
        conaffinity = contype
        policy = mujoco.mjtSleepPolicy.mjSLEEP_ALLOWED
    else:
        contype = lm.geom_contype[b.geoms].copy()
        conaffinity = lm.geom_conaffinity[b.geoms].copy()
        policy = mujoco.mjtSleepPolicy.mjSLEEP_NEVER
    tree = int(m.body_treeid[a.bodies.start])
    return SlotWrite(a, fields, contype, conaffinity, tree, int(policy), np.array(rest))


def apply(m: mujoco.MjModel, d: mujoco.MjData, w: SlotWrite) -> None:
    """Write `w` into the running room (m, d), on its tick thread, and put the slot's
    avatar at its rest pose (which wakes its tree)."""
    for arr, rows_, values in w.fields:
        arr[rows_] = values
    a = w.rows
    m.geom_contype[a.geoms] = w.contype
    m.geom_conaffinity[a.geoms] = w.conaffinity
    m.tree_sleep_policy[w.tree] = w.policy
    d.qpos[a.qpos] = w.rest  # writing a sleeping tree's state wakes it
    d.qvel[a.dofs] = 0.0
    d.qacc_warmstart[a.dofs] = 0.0
    d.qfrc_applied[a.dofs] = 0.0
    d.ctrl[a.actuators] = w.rest


__all__ = [
    "SLOT_ID0",
    "SlotRows",
    "SlotWrite",
    "apply",
    "float_fields",
    "park",
    "park_place",
    "prepare",
    "rows",
    "same_topology",
]
