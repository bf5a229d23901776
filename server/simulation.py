"""The main simulation of a room: every avatar and prop in one MuJoCo model.

`MainSimulation` is the one owner of a room's MjModel/MjData. Networking
never reaches inside; it hands over per-avatar commands and reads poses.

Joining and leaving rebuild the model (`compile_room`, pure, safe to run off
the tick thread: compiling releases the GIL) and `swap` it in at a tick
boundary, copying the state of every avatar and prop that stays bit for bit
(qpos, qvel, warm start), so that nobody else is disturbed.

Per step, each avatar is driven by its method:
- PLIANT: low-gain servo to the target plus the client's feedforward torque
  (clamped to the avatar's torque limits);
- PD-WEAK / PD-STRONG: the servo alone;
- ONEWAY: the state is overwritten with the target (kinematic): contacts
  push props but never move the avatar.
A NaN or diverging avatar is put back on its target alone; the others
keep their state.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass, field

import mujoco
import numpy as np
import numpy.typing as npt

from pliant.server.scene import Scene, add_scene
from pliant.shared.avatar import TIMESTEP, AvatarModel
from pliant.shared.config import Method, check_k_stiff, gains_for_method
from pliant.shared.control.servo import set_servo_gains
from pliant.shared.errors import ConfigError
from pliant.shared.gains import avatar_gains, stiffened
from pliant.shared.rotations import quat_from_axis_angle

Array = npt.NDArray[np.float64]

MAX_SPEED = 100.0  # [m/s or rad/s] beyond this an avatar counts as diverged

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


@dataclass
class Command:
    """The latest instruction for an avatar."""

    target: Array
    torque: Array | None = None
    k_stiff: float = 1.0
    target_velocity: Array | None = None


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
            spare. Same physics up to the solver tolerance.
        iterations: Newton iterations at most per step (MuJoCo's 100; a
            touching room needed about 3 to 6).
        tolerance: Newton's relative stopping tolerance (MuJoCo's 1e-8).
        ls_iterations: line-search iterations at most (MuJoCo's 50).
    """

    islands: bool = False
    iterations: int = 100
    tolerance: float = 1e-8
    ls_iterations: int = 50


#: The settings every room compiles with.
SOLVER = SolverSettings()


def compile_room(
    scene: Scene,
    entries: Iterable[AvatarEntry],
    timestep: float = TIMESTEP,
    solver: SolverSettings = SOLVER,
) -> RoomModel:
    """Build and compile a room model. Pure: safe to call from any thread."""
    if not (math.isfinite(timestep) and 1e-4 <= timestep <= 0.01):
        raise ConfigError(f"timestep = {timestep!r} s is out of range [0.0001, 0.01]")
    entries = list(entries)
    spec = mujoco.MjSpec()
    spec.modelname = f"room-{scene.name}"
    spec.compiler.degree = False
    spec.option.timestep = timestep
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_DISCRETE
    spec.option.solver = mujoco.mjtSolver.mjSOL_NEWTON
    spec.option.iterations = solver.iterations
    spec.option.tolerance = solver.tolerance
    spec.option.ls_iterations = solver.ls_iterations
    if not solver.islands:
        spec.option.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_ISLAND)
    spec.visual.global_.offwidth = 1280
    spec.visual.global_.offheight = 720
    add_scene(spec, scene)
    for e in entries:
        child = mujoco.MjSpec.from_string(e.avatar.mjcf)
        child.option.timestep = timestep
        frame = spec.worldbody.add_frame(
            pos=[e.placement.x, e.placement.y, 0.0],
            quat=list(quat_from_axis_angle((0, 0, 1), e.placement.yaw)),
        )
        spec.attach(child, prefix=e.prefix, frame=frame)
    model = spec.compile()
    avatars: dict[int, AvatarIndex] = {}
    geom_player = np.full(model.ngeom, -1, dtype=np.int64)
    for n, e in enumerate(entries):
        first = model.joint(e.prefix + e.avatar.dofs[0].name)
        adr = int(model.jnt_qposadr[first.id])
        vadr = int(model.jnt_dofadr[first.id])
        body0 = int(model.body(e.prefix + e.avatar.bodies[0]).id)
        nb = len(e.avatar.bodies)
        geoms = [g for g in range(model.ngeom) if body0 <= model.geom_bodyid[g] < body0 + nb]
        gs = slice(min(geoms), max(geoms) + 1)
        geom_player[gs] = e.player_id
        model.geom_rgba[gs] = PALETTE[n % len(PALETTE)]
        cfg = gains_for_method(e.method, e.avatar.gains)
        kp, kv = avatar_gains(e.avatar.inertia, cfg, [d.bone for d in e.avatar.dofs])
        if e.method is Method.ONEWAY:
            kp, kv = np.zeros_like(kp), np.zeros_like(kv)
        a0 = int(model.actuator(e.prefix + e.avatar.dofs[0].name).id)
        act = slice(a0, a0 + e.avatar.nv)
        qpos = slice(adr, adr + e.avatar.nv)
        dofs = slice(vadr, vadr + e.avatar.nv)
        avatars[e.player_id] = AvatarIndex(e, qpos, dofs, act, slice(body0, body0 + nb), gs, kp, kv)
        set_servo_gains(model, act, kp, kv)
    props = {p.name: int(model.body(f"prop/{p.name}").id) for p in scene.props if p.free}
    floor = int(model.geom("floor").id)
    return RoomModel(model, scene, avatars, props, geom_player, mujoco.MjData(model), floor)


class MainSimulation:
    """Owns a room's MjModel/MjData and steps it."""

    def __init__(self, scene: Scene | None = None, timestep: float = TIMESTEP) -> None:
        self.timestep = timestep
        self.scene = scene or Scene()
        self.room = compile_room(self.scene, [], timestep)
        self.data = mujoco.MjData(self.room.model)
        self.commands: dict[int, Command] = {}
        self._k_applied: dict[int, float] = {}
        self.tick = 0
        self.resets: dict[int, int] = {}
        self._init_props(self.room, self.data, set(self.room.props))
        mujoco.mj_forward(self.room.model, self.data)

    # --- membership ---------------------------------------------------------

    @property
    def model(self) -> mujoco.MjModel:
        return self.room.model

    @property
    def entries(self) -> list[AvatarEntry]:
        return [a.entry for a in self.room.avatars.values()]

    def plan(self, add: Iterable[AvatarEntry] = (), remove: Iterable[int] = ()) -> RoomModel:
        """Compile the room with these changes (call off the tick thread if you like)."""
        gone = set(remove)
        entries = [e for e in self.entries if e.player_id not in gone]
        new = list(add)
        ids = {e.player_id for e in entries}
        for e in new:
            if e.player_id in ids:
                raise ConfigError(f"player {e.player_id} is already in the room")
            ids.add(e.player_id)
        return compile_room(self.scene, entries + new, self.timestep)

    def swap(self, room: RoomModel) -> None:
        """Install a recompiled room at a tick boundary; state of everything that stays is kept."""
        old, od = self.room, self.data
        # a RoomModel is swapped in once: its fresh MjData becomes the room's
        nd = room.data if room.data is not None else mujoco.MjData(room.model)
        nd.time = od.time
        for pid, idx in room.avatars.items():
            prev = old.avatars.get(pid)
            if prev is None:
                nd.qpos[idx.qpos] = idx.entry.avatar.rest_qpos()
                continue
            nd.qpos[idx.qpos] = od.qpos[prev.qpos]
            for arr in ("qvel", "qacc_warmstart", "qfrc_applied"):
                getattr(nd, arr)[idx.dofs] = getattr(od, arr)[prev.dofs]
            nd.ctrl[idx.act] = od.ctrl[prev.act]
        fresh = set()
        for name, body in room.props.items():
            if name in old.props:
                ja, jb = old.model.body_jntadr[old.props[name]], room.model.body_jntadr[body]
                qa, qb = old.model.jnt_qposadr[ja], room.model.jnt_qposadr[jb]
                va, vb = old.model.jnt_dofadr[ja], room.model.jnt_dofadr[jb]
                nd.qpos[qb : qb + 7] = od.qpos[qa : qa + 7]
                nd.qvel[vb : vb + 6] = od.qvel[va : va + 6]
                nd.qacc_warmstart[vb : vb + 6] = od.qacc_warmstart[va : va + 6]
            else:
                fresh.add(name)
        self._init_props(room, nd, fresh)
        self.room, self.data = room, nd
        self._k_applied = {}
        self.commands = {pid: c for pid, c in self.commands.items() if pid in room.avatars}
        mujoco.mj_kinematics(room.model, nd)  # poses for readers; the next step does the rest

    def add_avatar(self, entry: AvatarEntry) -> AvatarIndex:
        self.swap(self.plan(add=[entry]))
        return self.room.avatars[entry.player_id]

    def remove_avatar(self, player_id: int) -> None:
        self.swap(self.plan(remove=[player_id]))

    def set_scene(self, scene: Scene) -> None:
        self.scene = scene
        self.swap(compile_room(scene, self.entries, self.timestep))

    def _init_props(self, room: RoomModel, data: mujoco.MjData, names: set[str]) -> None:
        for p in room.scene.props:
            if p.free and p.name in names:
                j = room.model.body_jntadr[room.props[p.name]]
                qa, va = room.model.jnt_qposadr[j], room.model.jnt_dofadr[j]
                data.qpos[qa : qa + 3] = p.pos
                data.qpos[qa + 3 : qa + 7] = p.quat
                data.qvel[va : va + 3] = p.vel

    # --- control ------------------------------------------------------------

    def index(self, player_id: int) -> AvatarIndex:
        try:
            return self.room.avatars[player_id]
        except KeyError:
            raise ConfigError(f"no avatar for player {player_id} in this room") from None

    def set_command(
        self,
        player_id: int,
        target: Array,
        torque: Array | None = None,
        k_stiff: float = 1.0,
        target_velocity: Array | None = None,
    ) -> None:
        """Set what an avatar does from the next step on (validated; torques clamped)."""
        idx = self.index(player_id)
        av = idx.entry.avatar
        target = np.asarray(target, dtype=np.float64)
        if target.shape != (av.nv,) or not np.all(np.isfinite(target)):
            raise ConfigError(f"target must be {av.nv} finite numbers")
        if torque is not None:
            torque = np.asarray(torque, dtype=np.float64)
            if torque.shape != (av.nv,) or not np.all(np.isfinite(torque)):
                raise ConfigError(f"torque must be {av.nv} finite numbers")
            torque = np.clip(torque, -av.torque_limit, av.torque_limit)
        if target_velocity is not None:
            target_velocity = np.asarray(target_velocity, dtype=np.float64)
            if target_velocity.shape != (av.nv,) or not np.all(np.isfinite(target_velocity)):
                raise ConfigError(f"target velocity must be {av.nv} finite numbers")
        self.commands[player_id] = Command(
            av.clamp(target), torque, check_k_stiff(k_stiff), target_velocity
        )

    def _apply(self) -> None:
        m, d = self.room.model, self.data
        for pid, idx in self.room.avatars.items():
            cmd = self.commands.get(pid)
            if cmd is None:
                continue
            method = idx.entry.method
            if method is Method.ONEWAY:
                prev = d.qpos[idx.qpos].copy()
                d.qpos[idx.qpos] = cmd.target
                if cmd.target_velocity is not None:
                    d.qvel[idx.dofs] = cmd.target_velocity
                else:
                    d.qvel[idx.dofs] = (cmd.target - prev) / m.opt.timestep
                continue
            if self._k_applied.get(pid) != cmd.k_stiff:
                kp, kv = stiffened(idx.kp, idx.kv, cmd.k_stiff)
                set_servo_gains(m, idx.act, kp, kv)
                self._k_applied[pid] = cmd.k_stiff
            d.ctrl[idx.act] = cmd.target
            use_ff = method is Method.PLIANT and cmd.torque is not None
            d.qfrc_applied[idx.dofs] = cmd.torque if use_ff else 0.0

    def step(self, n: int = 1) -> None:
        """Advance n steps; a diverged avatar is put back on its target alone.

        MuJoCo resets the whole simulation when an acceleration blows up; the
        state before the step is restored instead, the avatar that owns the
        offending DoF is reset, and the step is taken again.
        """
        m = self.room.model
        warn = self.data.warning[mujoco.mjtWarning.mjWARN_BADQACC]
        for _ in range(n):
            self._apply()
            for pid in self._diverged():
                self.reset_avatar(pid)
            d = self.data
            q0, v0, w0, t0 = d.qpos.copy(), d.qvel.copy(), d.qacc_warmstart.copy(), d.time
            count = warn.number
            mujoco.mj_step(m, d)
            bad = self._diverged()
            if warn.number != count:
                d.qpos[:], d.qvel[:], d.qacc_warmstart[:], d.time = q0, v0, w0, t0
                bad = bad or self._owner_of_dof(int(warn.lastinfo))
            if bad:
                if warn.number == count:
                    d.qpos[:], d.qvel[:], d.qacc_warmstart[:], d.time = q0, v0, w0, t0
                for pid in bad:
                    self.reset_avatar(pid)
                mujoco.mj_step(m, d)
            self.tick += 1

    def _owner_of_dof(self, dof: int) -> list[int]:
        for pid, idx in self.room.avatars.items():
            if idx.dofs.start <= dof < idx.dofs.stop:
                return [pid]
        return []

    def _diverged(self) -> list[int]:
        d = self.data
        if (
            np.isfinite(d.qpos).all()
            and np.isfinite(d.qvel).all()
            and np.abs(d.qvel).max(initial=0.0) <= MAX_SPEED
        ):
            return []  # the common case, checked for the whole room at once
        out = []
        for pid, idx in self.room.avatars.items():
            q, v = d.qpos[idx.qpos], d.qvel[idx.dofs]
            if (
                not (np.all(np.isfinite(q)) and np.all(np.isfinite(v)))
                or np.abs(v).max() > MAX_SPEED
            ):
                out.append(pid)
        return out

    def reset_avatar(self, player_id: int, qpos: Array | None = None) -> None:
        """Put one avatar at qpos (default: its target, else rest) with zero velocity."""
        idx = self.index(player_id)
        cmd = self.commands.get(player_id)
        if qpos is not None:
            q = np.asarray(qpos, dtype=np.float64)
        else:
            q = cmd.target if cmd is not None else idx.entry.avatar.rest_qpos()
        self.data.qpos[idx.qpos] = q
        self.data.qvel[idx.dofs] = 0.0
        self.data.qacc_warmstart[idx.dofs] = 0.0
        mujoco.mj_kinematics(self.room.model, self.data)
        if qpos is None:
            self.resets[player_id] = self.resets.get(player_id, 0) + 1

    # --- reading ------------------------------------------------------------

    def qpos(self, player_id: int) -> Array:
        out: Array = self.data.qpos[self.index(player_id).qpos].copy()
        return out

    def qvel(self, player_id: int) -> Array:
        out: Array = self.data.qvel[self.index(player_id).dofs].copy()
        return out

    def body_poses(self, player_id: int) -> tuple[Array, Array]:
        """World positions (nb, 3) and orientations (nb, 4) of an avatar's bodies."""
        b = self.index(player_id).bodies
        return self.data.xpos[b].copy(), self.data.xquat[b].copy()

    def prop_pose(self, name: str) -> tuple[Array, Array]:
        b = self.room.props[name]
        return self.data.xpos[b].copy(), self.data.xquat[b].copy()

    def prop_state(self, name: str) -> tuple[Array, Array]:
        """A free prop's qpos (7,) and qvel (6,)."""
        j = self.room.model.body_jntadr[self.room.props[name]]
        qa, va = self.room.model.jnt_qposadr[j], self.room.model.jnt_dofadr[j]
        return self.data.qpos[qa : qa + 7].copy(), self.data.qvel[va : va + 6].copy()

    def prop_velocity(self, name: str) -> Array:
        j = self.room.model.body_jntadr[self.room.props[name]]
        va = self.room.model.jnt_dofadr[j]
        out: Array = self.data.qvel[va : va + 3].copy()
        return out
