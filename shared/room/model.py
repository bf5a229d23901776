"""A room's compiled model: the scene with every avatar attached, and where each sits.

`compile_room` is pure and runs off the tick thread. It writes the room as
one MJCF text (`room_xml`: the scene's world, then one frame per avatar
holding an MJCF `<attach>` of that avatar's model, which travels as an
asset) and MuJoCo parses, attaches and compiles it in one call,
`MjModel.from_xml_string`, which releases the GIL nearly throughout. Built
with mjSpec instead (`MjSpec.attach` per avatar, then compile), a room of
12 held the GIL for about 1 ms per attach (a throwaway GIL probe, not in
the repository), and the physics thread, which
needs the GIL several times a tick, waited behind it: the worst tick ran 3
to 13 steps late during joins (`pliant bench server`, "joins").

`carry_map` (also off the tick thread) gives the index arrays that move the
state of everything that stays from one compiled room into the next, so
that the swap on the tick thread is a handful of array copies.
"""

from __future__ import annotations

import functools
import math
import threading
import weakref
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field, replace

import mujoco
import numpy as np
import numpy.typing as npt

from pliant.shared.avatar import TIMESTEP, AvatarModel
from pliant.shared.config import GainConfig, Method, check_range, gains_for_method
from pliant.shared.control.servo import set_servo_gains
from pliant.shared.errors import ConfigError
from pliant.shared.gains import avatar_gains
from pliant.shared.room.scene import Scene, add_scene
from pliant.shared.room.slots import SlotRows, SlotWrite, park, rows
from pliant.shared.rotations import quat_from_axis_angle

Array = npt.NDArray[np.float64]
Index = npt.NDArray[np.int64]

#: Avatar colours by join order (the paper's actor was red-haired, the other white).
PALETTE = (
    (0.85, 0.35, 0.30, 1.0),
    (0.92, 0.92, 0.90, 1.0),
    (0.35, 0.55, 0.85, 1.0),
    (0.45, 0.75, 0.45, 1.0),
    (0.85, 0.70, 0.35, 1.0),
    (0.65, 0.45, 0.80, 1.0),
)


@dataclass(frozen=True)
class Placement:
    """Where a player's play space sits in the room: origin (x, y) [m] and yaw [rad]."""

    x: float = 0.0
    y: float = 0.0
    yaw: float = 0.0


@dataclass(frozen=True)
class AvatarEntry:
    player_id: int
    avatar: AvatarModel
    method: Method = Method.PLIANT
    placement: Placement = field(default_factory=Placement)

    @property
    def prefix(self) -> str:
        return f"p{self.player_id}/"


@dataclass(frozen=True)
class AvatarIndex:
    """Where one avatar lives in a compiled room model."""

    entry: AvatarEntry
    qpos: slice  # qpos addresses (all joints scalar, so nv of them)
    dofs: slice  # qvel / qfrc addresses
    act: slice  # actuator (ctrl) addresses, in DoF order
    bodies: slice  # body ids
    geoms: slice  # geom ids
    kp: Array  # (nv,) method gains at k_stiff = 1
    kv: Array

    def rows(self, model: mujoco.MjModel) -> SlotRows:
        """Its rows in `model` (the one it indexes), for writing it in place."""
        return rows(model, self.bodies, self.dofs, self.geoms, self.act, self.qpos)


@dataclass(frozen=True)
class SlotChange:
    """A join or leave written into a slot of the running room instead of a recompile
    (`MainSimulation.swap` applies it; see `pliant.shared.room.slots`).

    Attributes:
        base: the room it was planned against (weak).
        write: what to write, prepared at plan time.
    """

    base: weakref.ref[RoomModel]
    write: SlotWrite


@dataclass(frozen=True)
class RoomModel:
    """A compiled room: the model and where each avatar and prop sits in it."""

    model: mujoco.MjModel
    scene: Scene
    avatars: dict[int, AvatarIndex]
    props: dict[str, int]  # free prop name -> body id
    geom_player: Array  # (ngeom,) player id owning each geom, -1 for none
    data: mujoco.MjData | None = None  # allocated with the model, off the tick thread
    floor: int = 0  # geom id of the floor

    carry: StateMap | None = None  # from the room it was planned against (see `carry_map`)
    #: empty avatar slots by slot id (`compile_room`'s `empty`); never in `avatars`
    slots: dict[int, AvatarIndex] = field(default_factory=dict)
    change: SlotChange | None = None  # a slot join or leave to write (instead of `carry`)

    def prop_address(self, name: str) -> tuple[int, int]:
        """A free prop's first qpos and qvel addresses (7 and 6 of them: its free joint)."""
        j = self.model.body_jntadr[self.props[name]]
        return int(self.model.jnt_qposadr[j]), int(self.model.jnt_dofadr[j])


@dataclass(frozen=True)
class SolverSettings:
    """The room model's constraint-solver options: what one step of a full room costs.

    Measured with `pliant bench server` (bench/server.py), 2 ms step, on a
    2-core machine; the solve under the `discrete` integrator is most of a
    step once avatars touch.

    Attributes:
        islands: solve each constraint island on its own (MuJoCo's default).
            Off, one Newton solve covers the whole room: under `discrete` the
            per-island solves cost more than they save in full rooms (mj_step,
            32 avatars in pairs: 1.8 ms off against 2.1 ms on; a 16-avatar
            crowd: 1.36 against 1.69 ms); in small rooms off costs a little
            more (8 in pairs: 0.35 against 0.29 ms), where there is time to
            spare. Same physics up to the solver tolerance. MuJoCo 4.1.0 did not
            change this (its single-island fast paths): on, a step took 1.12 to
            1.19x as long in crowd 16 and 32 and pairs 32 (the same states
            stepped both ways, min of 10, thread CPU; 2026-12-25).
        solver: the constraint solver, Newton. PGS (projected Gauss-Seidel on
            the dual) costs far less here: its cost grows with the constraint rows
            (a touching crowd of 32: about 180), Newton's with the whole room's
            DoFs (1696 at 32: the sparse Cholesky of its Hessian is most of a
            step); the same states stepped both ways (MuJoCo 4.1.0, min of 10,
            thread CPU): crowd 32 1.9 against 5.3 ms, pairs 32 0.9 against 2.6
            ms. But under the `discrete` integrator PGS lets a servo-driven arm
            through a fixed post (75 mm, at 100 or 1000 iterations; Newton 0 mm:
            tests/server/test_simulation.py's post), so it is not an option.
            CG costs more than Newton: it ran into the 100-iteration cap
            (crowd 32: 9.5 against 4.4 ms a step, pairs 32 4.6 against 2.3).
        warmstart: start the solver from the last step's accelerations (MuJoCo's
            default; kept). Off, Newton starts from the unconstrained ones: in a
            touching room of sweeping arms that took fewer iterations (crowd 32:
            5.1 against 6.1 a step) and 4 to 8 % less of a step (the same states
            stepped both ways), but `pliant bench contact` moved: the thrown 9 kg
            object went 5.4 mm into PD-WEAK's avatar (0.0 warm; the other methods
            within 0.1 mm), past the 3 mm that every method but ONEWAY keeps.
        iterations: Newton iterations at most per step (MuJoCo's 100; a
            touching room needed about 3 to 6).
        tolerance: the relative stopping tolerance (MuJoCo's 1e-8).
        ls_iterations: Newton's line-search iterations at most (MuJoCo's 50).
    """

    islands: bool = False
    solver: mujoco.mjtSolver = mujoco.mjtSolver.mjSOL_NEWTON
    warmstart: bool = True
    iterations: int = 100
    tolerance: float = 1e-8
    ls_iterations: int = 50


#: The settings every room compiles with.
SOLVER = SolverSettings()

#: Contact margin of every avatar collider that has none of its own [m]: a contact
#: engages before the surfaces meet, so the solver starts braking a fast hand a step
#: earlier. Without it a 5 m/s hand travels a whole 2 ms step (10 mm) into its target
#: before any force acts (`pliant bench contact`: up to 9.2 mm deep). MuJoCo adds the
#: margins of a pair's two geoms: two avatars meet 18 mm apart, an avatar and a prop, a
#: wall or the floor 9 mm; props among themselves keep none (a margin on props lifted the
#: bottles off their table) and the feet keep their own negative one. An avatar's own
#: bodies do not collide (`shared/avatar.py`), so the margin cannot push its arms off
#: its chest (it did at 10 mm while they collided: recoveries doubled). 6 mm left 4.3 mm
#: of penetration in the thrown 9 kg and 1.5 kg objects with the target velocity on
#: (what the client ships); 9 mm leaves at most 2.1 mm.
AVATAR_CONTACT_MARGIN = 0.009


@functools.lru_cache(maxsize=16)
def scene_xml(scene: Scene, timestep: float = TIMESTEP, solver: SolverSettings = SOLVER) -> str:
    """The room's MJCF without avatars: options, floor, light and props (cached)."""
    spec = mujoco.MjSpec()
    spec.modelname = f"room-{scene.name}"
    spec.compiler.degree = False
    # compile on the calling thread: it already runs off the tick thread, and MuJoCo's
    # own compiler threads would take cores from the rooms' physics threads
    spec.compiler.usethread = False
    spec.option.timestep = timestep
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_DISCRETE
    spec.option.solver = solver.solver
    spec.option.iterations = solver.iterations
    spec.option.tolerance = solver.tolerance
    spec.option.ls_iterations = solver.ls_iterations
    if not solver.islands:
        spec.option.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_ISLAND)
    if not solver.warmstart:
        spec.option.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_WARMSTART)
    spec.visual.global_.offwidth = 1280
    spec.visual.global_.offheight = 720
    add_scene(spec, scene)
    spec.compile()  # to_xml needs a compiled spec
    xml: str = spec.to_xml()
    return xml


def _num(x: float) -> str:
    """A float as MJCF text that parses back to the same double."""
    x = float(x)
    if not math.isfinite(x):
        raise ConfigError(f"placement has a non-finite number: {x!r}")
    return repr(x)


def room_xml(
    scene: Scene,
    entries: Iterable[AvatarEntry],
    timestep: float = TIMESTEP,
    solver: SolverSettings = SOLVER,
) -> tuple[str, dict[str, bytes]]:
    """The room as MJCF text and its assets (each distinct avatar's MJCF, once).

    Avatar `e` becomes a frame at its placement holding `<attach model=...
    prefix="p{id}/"/>`: its names gain the prefix, exactly as mjSpec's attach
    would name them."""
    base = scene_xml(scene, timestep, solver)
    assets: dict[str, bytes] = {}
    models: list[str] = []
    frames: list[str] = []
    for e in entries:
        name = f"avatar-{e.avatar.hash[:16]}"
        if f"{name}.xml" not in assets:
            assets[f"{name}.xml"] = e.avatar.mjcf.encode()
            models.append(f'<model name="{name}" file="{name}.xml"/>')
        q = quat_from_axis_angle((0, 0, 1), e.placement.yaw)
        frames.append(
            f'<frame pos="{_num(e.placement.x)} {_num(e.placement.y)} 0" '
            f'quat="{" ".join(_num(v) for v in q)}">'
            f'<attach model="{name}" prefix="{e.prefix}"/></frame>\n'
        )
    head, sep, tail = base.rpartition("</worldbody>")
    if not sep:
        raise AssertionError("the scene's MJCF has no worldbody")
    xml = head + "".join(frames) + sep + tail
    if models:  # declared before the worldbody that attaches them
        top = xml.index(">", xml.index("<mujoco")) + 1
        xml = xml[:top] + "\n<asset>" + "".join(models) + "</asset>" + xml[top:]
    return xml, assets


_gains: dict[tuple[str, Method, GainConfig], tuple[Array, Array]] = {}
_gains_lock = threading.Lock()


def method_gains(avatar: AvatarModel, method: Method) -> tuple[Array, Array]:
    """kp, kv of an avatar's main-simulation servos under a method, at k_stiff = 1
    (zero for ONEWAY). Cached per avatar and method; the arrays are read-only."""
    key = (avatar.hash, method, avatar.gains)
    with _gains_lock:
        got = _gains.get(key)
    if got is not None:
        return got
    cfg = gains_for_method(method, avatar.gains)
    kp, kv = avatar_gains(avatar.inertia, cfg, [d.bone for d in avatar.dofs])
    if method is Method.ONEWAY:
        kp, kv = np.zeros_like(kp), np.zeros_like(kv)
    kp.setflags(write=False)
    kv.setflags(write=False)
    with _gains_lock:
        if len(_gains) >= 256:
            _gains.clear()
        _gains[key] = (kp, kv)
    return kp, kv


def compile_room(
    scene: Scene,
    entries: Iterable[AvatarEntry],
    timestep: float = TIMESTEP,
    solver: SolverSettings = SOLVER,
    wait_idle: Callable[[], object] | None = None,
    empty: Iterable[AvatarEntry] = (),
) -> RoomModel:
    """Build and compile a room model. Pure: safe to call from any thread.

    wait_idle: called just before the one step that holds the GIL for long
        (allocating the MjData, about 1 ms at 12 avatars); a room's background
        compile passes its physics thread's `IdleGate.wait`.
    empty: avatars of empty slots (ids from `slots.SLOT_ID0`, parked at
        `slots.park_place`): compiled collision-free and asleep, at their rest pose
        (`RoomModel.slots`); a room with slots solves islands apart (sleep needs it)."""
    check_range("timestep", timestep, 1e-4, 0.01)
    entries = list(entries)
    parked = list(empty)
    if parked:
        solver = replace(solver, islands=True)
    xml, assets = room_xml(scene, entries + parked, timestep, solver)
    model = mujoco.MjModel.from_xml_string(xml, assets)
    avatars: dict[int, AvatarIndex] = {}
    geom_player = np.full(model.ngeom, -1, dtype=np.int64)
    geom_body = model.geom_bodyid
    slots: dict[int, AvatarIndex] = {}
    for n, e in enumerate(entries + parked):
        first = model.joint(e.prefix + e.avatar.dofs[0].name).id
        adr = int(model.jnt_qposadr[first])
        vadr = int(model.jnt_dofadr[first])
        body0 = int(model.body(e.prefix + e.avatar.bodies[0]).id)
        nb = len(e.avatar.bodies)
        geoms = np.flatnonzero((geom_body >= body0) & (geom_body < body0 + nb))
        gs = slice(int(geoms[0]), int(geoms[-1]) + 1)
        if n < len(entries):
            geom_player[gs] = e.player_id
        model.geom_rgba[gs] = PALETTE[n % len(PALETTE)]
        own = model.geom_margin[gs]
        model.geom_margin[gs] = np.where(own == 0.0, AVATAR_CONTACT_MARGIN, own)
        kp, kv = method_gains(e.avatar, e.method)
        a0 = int(model.actuator(e.prefix + e.avatar.dofs[0].name).id)
        act = slice(a0, a0 + e.avatar.nv)
        qpos = slice(adr, adr + e.avatar.nv)
        dofs = slice(vadr, vadr + e.avatar.nv)
        idx = AvatarIndex(e, qpos, dofs, act, slice(body0, body0 + nb), gs, kp, kv)
        set_servo_gains(model, act, kp, kv)
        if n < len(entries):
            avatars[e.player_id] = idx
            continue
        slots[e.player_id] = idx
        park(model, idx.rows(model))
        model.qpos0[qpos] = e.avatar.rest_qpos()  # its data starts there, asleep
    if parked:
        model.opt.enableflags |= int(mujoco.mjtEnableBit.mjENBL_SLEEP)  # before the data
    props = {p.name: int(model.body(f"prop/{p.name}").id) for p in scene.props if p.free}
    floor = int(model.geom("floor").id)
    if wait_idle is not None:
        wait_idle()
    data = mujoco.MjData(model)
    return RoomModel(model, scene, avatars, props, geom_player, data, floor, slots=slots)


@dataclass(frozen=True)
class StateMap:
    """Where the state of everything that stays moves when one room replaces another.

    Each pair is (addresses in the new room, addresses in the old one); `rest`
    gives the new avatars' qpos addresses and values; `fresh_props` the free
    props the old room did not have (they start where the scene puts them);
    `roots` the qpos addresses of the new room's avatars' three root slides.
    `ready`: the planner prepared the new room for its swap off the tick thread
    (`MainSimulation.plan`: its data's memory touched by a rehearsal step and reset,
    its world's geoms marked for ghosts), so the swap does not."""

    base: weakref.ref[RoomModel]  # the old room (weak: rooms never keep their past alive)
    qpos: tuple[Index, Index]
    dofs: tuple[Index, Index]
    act: tuple[Index, Index]
    rest: tuple[Index, Array]
    fresh_props: frozenset[str]
    roots: Index
    ready: bool = False


def _span(s: slice) -> Index:
    return np.arange(s.start, s.stop, dtype=np.int64)


def carry_map(old: RoomModel, new: RoomModel) -> StateMap:
    """The index arrays that carry state from `old` into `new` (see StateMap)."""
    q: list[tuple[Index, Index]] = []
    v: list[tuple[Index, Index]] = []
    a: list[tuple[Index, Index]] = []
    rest: list[tuple[Index, Array]] = []
    for pid, idx in new.avatars.items():
        prev = old.avatars.get(pid)
        if prev is None:
            rest.append((_span(idx.qpos), idx.entry.avatar.rest_qpos()))
            continue
        q.append((_span(idx.qpos), _span(prev.qpos)))
        v.append((_span(idx.dofs), _span(prev.dofs)))
        a.append((_span(idx.act), _span(prev.act)))
    fresh = set()
    for name in new.props:
        if name not in old.props:
            fresh.add(name)
            continue
        (qa, va), (qb, vb) = old.prop_address(name), new.prop_address(name)
        q.append((np.arange(qb, qb + 7), np.arange(qa, qa + 7)))
        v.append((np.arange(vb, vb + 6), np.arange(va, va + 6)))

    def cat(pairs: list[tuple[Index, Index]]) -> tuple[Index, Index]:
        if not pairs:
            return np.zeros(0, np.int64), np.zeros(0, np.int64)
        return np.concatenate([p[0] for p in pairs]), np.concatenate([p[1] for p in pairs])

    rest_idx = np.concatenate([r[0] for r in rest]) if rest else np.zeros(0, np.int64)
    rest_val = np.concatenate([r[1] for r in rest]) if rest else np.zeros(0)
    starts = [idx.qpos.start for idx in new.avatars.values()]
    roots = (np.asarray(starts, dtype=np.int64)[:, None] + np.arange(3)).ravel()
    return StateMap(
        weakref.ref(old),
        cat(q),
        cat(v),
        cat(a),
        (rest_idx, rest_val),
        frozenset(fresh),
        roots.astype(np.int64) if starts else np.zeros(0, np.int64),
    )
