"""The main simulation of a room: every avatar and prop in one MuJoCo model.

`MainSimulation` is the one owner of a room's MjModel/MjData. Networking
never reaches inside; it hands over per-avatar commands and reads poses.

Joining and leaving rebuild the model (`plan`: `compile_room` in
shared/room/model.py, pure, run off the tick thread) and `swap` it in at a tick
boundary, copying the state of every avatar and prop that stays bit for bit
(qpos, qvel, warm start, applied forces, controls), so that nobody else is
disturbed. The copy is a few array gathers along index maps that `plan`
prepares (`carry_map`); `plan` also runs one rehearsal step on the fresh MjData
and resets it, so that the first step on the tick thread does not fault in its
memory (`_prepare`). What a swap costs the tick thread at 12 avatars (`pliant
bench server`'s `join_tick_us`): about 0.16 ms, of which the poses
(`mj_kinematics`) and, for a join, the ghost check's collision detection are
most.

Per step, each avatar is driven by its method:
- PLIANT: low-gain servo to the target plus the client's feedforward torque
  (clamped to the avatar's torque limits);
- PD-WEAK / PD-STRONG: the servo alone;
- ONEWAY: the state is overwritten with the target (kinematic): contacts
  push props but never move the avatar.
A NaN or diverging avatar, or one whose root left the room (`MAX_ROOT_TRAVEL`), is put
back on its target alone (on its rest pose if the target is outside the room too); the
others keep their state. Each reset is counted by player and reason (`reset_reasons`).
"""

from __future__ import annotations

import logging
import math
import weakref
from collections.abc import Callable, Iterable
from dataclasses import replace

import mujoco
import numpy as np
import numpy.typing as npt

from pliant.server.command import Command
from pliant.server.ghosts import GHOST_CHECK_TICKS, Ghosts, mark_world
from pliant.shared.avatar import TIMESTEP, AvatarModel, build_avatar
from pliant.shared.config import UNIT_K_STIFF, Method
from pliant.shared.control.servo import set_servo_gains
from pliant.shared.errors import ConfigError
from pliant.shared.gains import stiffened
from pliant.shared.room.model import (
    AvatarEntry,
    AvatarIndex,
    Placement,
    RoomModel,
    SlotChange,
    StateMap,
    carry_map,
    compile_room,
)
from pliant.shared.room.scene import Scene
from pliant.shared.room.slots import SLOT_ID0, apply, park_place, prepare, same_topology

Array = npt.NDArray[np.float64]

log = logging.getLogger("pliant.simulation")
_SLEEP = int(mujoco.mjtEnableBit.mjENBL_SLEEP)
MAX_SPEED = 100.0  # [m/s or rad/s] beyond this an avatar counts as diverged
MAX_PLACE_OVERLAP = 0.02  # [m] a reset never puts an avatar deeper into another
#: [m] how far an avatar's root may travel from its play space along each axis: well
#: inside what a snapshot can carry (|position| < 16384 m at the default 10 bits), so
#: that no avatar can make the room's snapshots unencodable.
MAX_ROOT_TRAVEL = 1000.0

#: Why an avatar was reset (the `reason` of `reset_reasons` and of the metric).
NOT_FINITE = "not_finite"  # a NaN or an infinity in its state
TOO_FAST = "too_fast"  # a speed above MAX_SPEED
SOLVER = "solver"  # MuJoCo's accelerations blew up at one of its DoFs
OUT_OF_BOUNDS = "out_of_bounds"  # its root beyond MAX_ROOT_TRAVEL
RESET_REASONS = (NOT_FINITE, TOO_FAST, SOLVER, OUT_OF_BOUNDS)


class MainSimulation:
    """Owns a room's MjModel/MjData and steps it.

    slots: empty avatar slots of `slot_avatar`'s topology (default: the default
    avatar) to compile the room with (see `pliant.shared.room.slots`): a join of that
    topology, or a leave, is then written into a slot in place (`plan` compiles the
    avatar alone; `swap` writes it) instead of recompiling the room. 0: every join
    and leave recompiles (the default). Other joins, and joins past the slots,
    recompile the room, keeping as many empty slots as it had room for."""

    def __init__(
        self,
        scene: Scene | None = None,
        timestep: float = TIMESTEP,
        slots: int = 0,
        slot_avatar: AvatarModel | None = None,
    ) -> None:
        self.timestep = timestep
        self.scene = scene or Scene()
        if slots < 0:
            raise ConfigError(f"slots must be 0 or more, got {slots}")
        self.slot_avatar = slot_avatar or (build_avatar() if slots else None)
        self.capacity = slots  # avatars the room holds without recompiling
        self.room = compile_room(self.scene, [], timestep, empty=self._empty(slots, set()))
        assert self.room.data is not None  # compile_room allocates it
        self.data = self.room.data
        self.commands: dict[int, Command] = {}
        self._k_applied: dict[int, float] = {}
        self.tick = 0
        self.resets: dict[int, int] = {}  # resets by player id
        self.reset_reasons: dict[tuple[int, str], int] = {}  # by (player id, reason)
        self._roots = _root_slides_of(self.room)  # set again at every swap
        self.ghosts = Ghosts()  # avatars placed into others, passing through them
        mark_world(self.room.model, self.room.geom_player)
        self._init_props(self.room, self.data, set(self.room.props))
        mujoco.mj_forward(self.room.model, self.data)

    # --- membership ---------------------------------------------------------

    @property
    def model(self) -> mujoco.MjModel:
        return self.room.model

    @property
    def entries(self) -> list[AvatarEntry]:
        return [a.entry for a in self.room.avatars.values()]

    def _empty(self, n: int, taken: set[int]) -> list[AvatarEntry]:
        """Entries of n empty slots, at park places no slot in `taken` holds."""
        if n <= 0 or self.slot_avatar is None:
            return []
        out: list[AvatarEntry] = []
        k = 0
        while len(out) < n:
            if SLOT_ID0 + k not in taken:
                x, y = park_place(k)
                out.append(
                    AvatarEntry(SLOT_ID0 + k, self.slot_avatar, Method.PLIANT, Placement(x, y))
                )
            k += 1
        return out

    def plan(
        self,
        add: Iterable[AvatarEntry] = (),
        remove: Iterable[int] = (),
        wait_idle: Callable[[], object] | None = None,
    ) -> RoomModel:
        """Compile the room with these changes (call off the tick thread if you like;
        `wait_idle` as in `compile_room`). In a room with slots, one join or one leave
        of the slots' topology compiles only that avatar (`RoomModel.change`)."""
        gone = set(remove)
        entries = [e for e in self.entries if e.player_id not in gone]
        new = list(add)
        ids = {e.player_id for e in entries}
        for e in new:
            if e.player_id in ids:
                raise ConfigError(f"player {e.player_id} is already in the room")
            ids.add(e.player_id)
        written = self._plan_slot(new, gone, wait_idle)
        if written is not None:
            return written
        empty = self._empty(self.capacity - len(entries) - len(new), set())
        room = compile_room(
            self.scene, entries + new, self.timestep, wait_idle=wait_idle, empty=empty
        )
        return replace(room, carry=self._prepare(room, carry_map(self.room, room)))

    def _prepare(self, room: RoomModel, carry: StateMap) -> StateMap:
        """Ready a recompiled room for its swap, off the tick thread: what does not
        depend on the live state at the swap. -> `carry`, marked `ready`.

        A fresh MjData's arena (tens of MB) has never been touched: the first step on it
        took about 100 page faults and 0.5 ms more than the step before the swap (12
        avatars). A rehearsal step from the state as it is now (read while the tick
        thread may write it: only which memory the step touches matters) touches what a
        step touches; `mj_resetData` then makes the data what `MjData(model)` made, and
        the swap writes the real state at its tick as before. The world's geoms get
        their ghost bits here too (`mark_world`: the compiled bits are the same in
        every room)."""
        nd = room.data
        if nd is None:
            return carry
        _carry_state(carry, self.data, nd)
        self._init_props(room, nd, set(carry.fresh_props))
        mujoco.mj_step(room.model, nd)  # releases the GIL
        mujoco.mj_resetData(room.model, nd)  # as it was made (also GIL-free)
        mark_world(room.model, room.geom_player)
        return replace(carry, ready=True)

    def _plan_slot(
        self, new: list[AvatarEntry], gone: set[int], wait_idle: Callable[[], object] | None
    ) -> RoomModel | None:
        """A join into a free slot, or a leave that empties one; None: recompile."""
        room, m = self.room, self.room.model
        if self.slot_avatar is None or len(new) + len(gone) != 1:
            return None
        if new:
            if not room.slots:
                return None
            e = new[0]
            sid, slot = next(iter(room.slots.items()))
            lone = compile_room(self.scene, [e], self.timestep, wait_idle=wait_idle)
            src = lone.avatars[e.player_id]
            a, b = slot.rows(m), src.rows(lone.model)
            if not same_topology(m, a, lone.model, b):
                return None
            idx = replace(slot, entry=e, kp=src.kp, kv=src.kv)
            avatars = {**room.avatars, e.player_id: idx}
            slots = {k: v for k, v in room.slots.items() if k != sid}
            owner = e.player_id
            write = prepare(m, a, lone.model, b, e.avatar.rest_qpos(), empty=False)
        else:
            pid = next(iter(gone))
            if pid not in room.avatars or not m.opt.enableflags & _SLEEP:
                return None  # (a room grown past its slots compiled without sleep)
            (e,) = self._empty(1, set(room.slots))
            lone = compile_room(self.scene, [e], self.timestep, wait_idle=wait_idle)
            src = lone.avatars[e.player_id]
            slot = room.avatars[pid]
            a, b = slot.rows(m), src.rows(lone.model)
            if not same_topology(m, a, lone.model, b):
                return None
            idx = replace(slot, entry=e, kp=src.kp, kv=src.kv)
            avatars = {k: v for k, v in room.avatars.items() if k != pid}
            slots = {**room.slots, e.player_id: idx}
            owner = -1
            write = prepare(m, a, lone.model, b, e.avatar.rest_qpos(), empty=True)
        geom_player = room.geom_player.copy()
        geom_player[slot.geoms] = owner
        change = SlotChange(weakref.ref(room), write)
        return replace(
            room,
            avatars=avatars,
            slots=slots,
            geom_player=geom_player,
            data=None,
            carry=None,
            change=change,
        )

    def swap(self, room: RoomModel) -> tuple[RoomModel, mujoco.MjData]:
        """Install a recompiled room at a tick boundary; state of everything that stays is kept.

        -> the room and data it replaced. Freeing them holds the GIL (about 0.5 ms
        at 12 avatars, timed by hand; the swap itself is `pliant bench server`'s
        "swap_ms"): a physics thread hands them to a background thread to drop.
        A slot change (`room.change`) is written into the running model instead: the
        data stays, and so does everyone else's state."""
        old, od = self.room, self.data
        if room.change is not None:
            return self._write_slot(room)
        carry = room.carry
        if carry is None or carry.base() is not old:  # planned against another room
            carry = carry_map(old, room)
        # a RoomModel is swapped in once: its fresh MjData becomes the room's
        nd = room.data if room.data is not None else mujoco.MjData(room.model)
        nd.time = od.time
        _carry_state(carry, od, nd)
        if carry.fresh_props:
            self._init_props(room, nd, set(carry.fresh_props))
        self.room, self.data = room, nd
        self._roots = carry.roots
        # a compiled room's servos are at k_stiff = 1 (`compile_room`): re-set only others
        self._k_applied = dict.fromkeys(room.avatars, float(UNIT_K_STIFF))
        self.commands = {pid: c for pid, c in self.commands.items() if pid in room.avatars}
        if not carry.ready:  # (`plan` marked the world already)
            mark_world(room.model, room.geom_player)
        if self.ghosts:
            self.ghosts.carry(room.model, room.geom_player)
        mujoco.mj_kinematics(room.model, nd)  # poses for readers; the next step does the rest
        self._ghost_if_inside(set(room.avatars) - set(old.avatars))
        return old, od

    def _write_slot(self, room: RoomModel) -> tuple[RoomModel, mujoco.MjData]:
        c = room.change
        assert c is not None
        old, d = self.room, self.data
        if c.base() is not old:
            raise ConfigError("this slot change was planned against another room")
        apply(old.model, d, c.write)
        self.room = replace(room, data=d, change=None)
        self._roots = _root_slides_of(self.room)
        # the slot's servos are written at k_stiff = 1; everyone else's stay as applied
        self._k_applied = {
            pid: float(UNIT_K_STIFF) if pid not in old.avatars else self._k_applied.get(pid, -1.0)
            for pid in self.room.avatars
        }
        self.commands = {pid: x for pid, x in self.commands.items() if pid in self.room.avatars}
        mujoco.mj_kinematics(self.room.model, d)
        self._ghost_if_inside(set(self.room.avatars) - set(old.avatars))
        return old, d

    # --- ghosts (server/ghosts.py) ---------------------------------------------

    def _ghost_if_inside(self, players: Iterable[int]) -> None:
        """Each of `players` (placed at the current poses) that reaches more than
        MAX_PLACE_OVERLAP into another avatar becomes a ghost."""
        if len(self.room.avatars) < 2:
            return
        for pid in players:
            if pid not in self.ghosts and self._overlap(pid) > MAX_PLACE_OVERLAP:
                self.ghosts.add(self.room.model, self.room.geom_player, pid)
                log.info("player %d was placed inside another avatar: a ghost until clear", pid)

    def _release_ghosts(self) -> None:
        """Give each ghost clear of the other avatars its collisions back."""
        m = self.room.model
        mujoco.mj_kinematics(m, self.data)
        for pid in self.ghosts.players:
            self.ghosts.release(m, pid)
            if self._overlap(pid) > MAX_PLACE_OVERLAP:
                self.ghosts.add(m, self.room.geom_player, pid)

    def add_avatar(self, entry: AvatarEntry) -> AvatarIndex:
        self.swap(self.plan(add=[entry]))
        return self.room.avatars[entry.player_id]

    def _init_props(self, room: RoomModel, data: mujoco.MjData, names: set[str]) -> None:
        for p in room.scene.props:
            if p.free and p.name in names:
                qa, va = room.prop_address(p.name)
                data.qpos[qa : qa + 3] = p.pos
                data.qpos[qa + 3 : qa + 7] = p.quat
                data.qvel[va : va + 3] = p.vel

    # --- control ------------------------------------------------------------

    def index(self, player_id: int) -> AvatarIndex:
        try:
            return self.room.avatars[player_id]
        except KeyError:
            raise ConfigError(f"no avatar for player {player_id} in this room") from None

    def set_command(self, player_id: int, command: Command) -> None:
        """Set what an avatar does from the next step on (a checked `Command`)."""
        self.index(player_id)
        self.commands[player_id] = command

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
        offending DoF (or that ran past MAX_SPEED) is reset, and the step is taken
        again. A feedforward at the avatar's limits can spin a light link past
        MAX_SPEED in one step from rest (the limits follow the tracking gains, which
        a real clip needs, not the link's inertia): the retaken step's velocities
        of the reset avatar are clipped to MAX_SPEED, so no speed past it outlives
        a step.
        """
        m = self.room.model
        warn = self.data.warning[mujoco.mjtWarning.mjWARN_BADQACC]
        for _ in range(n):
            self._apply()
            for pid, why in self._diverged().items():
                self.reset_avatar(pid, reason=why)
            d = self.data
            q0, v0, w0, t0 = d.qpos.copy(), d.qvel.copy(), d.qacc_warmstart.copy(), d.time
            count = warn.number
            mujoco.mj_step(m, d)
            bad = self._diverged()
            if warn.number != count:
                d.qpos[:], d.qvel[:], d.qacc_warmstart[:], d.time = q0, v0, w0, t0
                if not bad:
                    bad = dict.fromkeys(self._owner_of_dof(int(warn.lastinfo)), SOLVER)
            if bad:
                if warn.number == count:
                    d.qpos[:], d.qvel[:], d.qacc_warmstart[:], d.time = q0, v0, w0, t0
                for pid, why in bad.items():
                    self.reset_avatar(pid, reason=why)
                mujoco.mj_step(m, d)
                for pid in bad:  # no faster than MAX_SPEED out of the retaken step
                    v = d.qvel[self.room.avatars[pid].dofs]  # a view
                    np.clip(v, -MAX_SPEED, MAX_SPEED, out=v)
            self.tick += 1
            if self.ghosts and self.tick % GHOST_CHECK_TICKS == 0:
                self._release_ghosts()

    def _owner_of_dof(self, dof: int) -> list[int]:
        for pid, idx in self.room.avatars.items():
            if idx.dofs.start <= dof < idx.dofs.stop:
                return [pid]
        return []

    def _root_slides(self) -> npt.NDArray[np.intp]:
        """qpos addresses of every avatar's three root slides (derived at each swap)."""
        return self._roots

    def _diverged(self) -> dict[int, str]:
        """The avatars to reset now, with why: player id -> reason."""
        d = self.data
        if _all_clear(d.qpos, d.qvel, self._root_slides()):
            return {}  # the common case, checked for the whole room at once
        out = {}
        for pid, idx in self.room.avatars.items():
            q, v = d.qpos[idx.qpos], d.qvel[idx.dofs]
            if not (np.all(np.isfinite(q)) and np.all(np.isfinite(v))):
                out[pid] = NOT_FINITE
            elif np.abs(q[:3]).max() > MAX_ROOT_TRAVEL:
                out[pid] = OUT_OF_BOUNDS
            elif np.abs(v).max() > MAX_SPEED:
                out[pid] = TOO_FAST
        return out

    @staticmethod
    def _in_bounds(q: Array) -> bool:
        """Whether a pose (nv,) is finite and keeps the root inside the room."""
        return bool(np.isfinite(q).all() and np.abs(q[:3]).max() <= MAX_ROOT_TRAVEL)

    def reset_avatar(
        self, player_id: int, qpos: Array | None = None, *, reason: str | None = None
    ) -> bool:
        """Put one avatar at qpos (default: its target, else rest) with zero velocity.

        A pose that would put it more than MAX_PLACE_OVERLAP into another avatar
        (a target inside someone, a first record that lands on someone) is not
        taken: the avatar goes to its rest pose at its place instead, and its servos
        bring it toward the target through the physics, as they would any push.
        Teleported into someone, the contact solver would throw both apart. A ONEWAY
        avatar is its targets by definition (kinematic: it passes through others
        anyway), so it always takes the pose. A pose outside the room
        (`MAX_ROOT_TRAVEL`) is never taken: the rest pose is.
        reason: why (one of RESET_REASONS); a reset without a `qpos` is counted in
            `resets` and `reset_reasons` (default reason: not_finite).
        -> whether it is at the pose asked for."""
        idx = self.index(player_id)
        cmd = self.commands.get(player_id)
        rest = idx.entry.avatar.rest_qpos()
        if qpos is not None:
            q = np.asarray(qpos, dtype=np.float64)
        else:
            q = cmd.target if cmd is not None else rest
        placed = True
        if not self._in_bounds(q):
            q, placed = rest, False
        m, d = self.room.model, self.data
        d.qpos[idx.qpos] = q
        d.qvel[idx.dofs] = 0.0
        d.qacc_warmstart[idx.dofs] = 0.0
        mujoco.mj_kinematics(m, d)
        if (
            idx.entry.method is not Method.ONEWAY
            and len(self.room.avatars) > 1
            and self._overlap(player_id) > MAX_PLACE_OVERLAP
        ):
            d.qpos[idx.qpos] = rest
            mujoco.mj_kinematics(m, d)
            placed = False
            self._ghost_if_inside([player_id])  # its rest pose, too, is inside someone
        if qpos is None:
            self.resets[player_id] = self.resets.get(player_id, 0) + 1
            key = (player_id, reason or NOT_FINITE)
            self.reset_reasons[key] = self.reset_reasons.get(key, 0) + 1
        return placed

    def resync_avatar(self, player_id: int, qpos: Array, qvel: Array | None = None) -> bool:
        """Put an avatar back on its client's state (qpos, qvel (nv,)), where that places
        it: inside the room and not into another avatar (MAX_PLACE_OVERLAP); else leave
        it as it is. Not a reset (nothing is counted).

        A PLIANT avatar needs it after its feedforward was cut (a stall of its records: the
        decay, then PD alone): the body is then off the client's tracking state, and the
        torques that come back were computed for that state, not for this one; fed to a
        body a good part of a radian away, in a fast move, they spin a light link past
        MAX_SPEED (tests/server/test_records.py). -> whether it was put there."""
        idx = self.index(player_id)
        d = self.data
        saved = d.qpos[idx.qpos].copy(), d.qvel[idx.dofs].copy(), d.qacc_warmstart[idx.dofs].copy()
        if self.reset_avatar(player_id, qpos):
            if qvel is not None:
                d.qvel[idx.dofs] = qvel
            return True
        d.qpos[idx.qpos], d.qvel[idx.dofs], d.qacc_warmstart[idx.dofs] = saved
        mujoco.mj_kinematics(self.room.model, d)
        return False

    def _overlap(self, player_id: int) -> float:
        """How deep [m] the avatar's colliders reach into other avatars' at the current
        poses (runs the collision detection; the next step runs it again anyway)."""
        m, d = self.room.model, self.data
        mujoco.mj_collision(m, d)
        if d.ncon == 0:
            return 0.0
        owner = self.room.geom_player[d.contact.geom[: d.ncon]]  # (ncon, 2) player ids
        mine = (owner == player_id).any(axis=1)
        other = np.where(owner[:, 0] == player_id, owner[:, 1], owner[:, 0])
        hits = mine & (other >= 0) & (other != player_id)
        if not hits.any():
            return 0.0
        return float(-d.contact.dist[: d.ncon][hits].min())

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

    def prop_state(self, name: str) -> tuple[Array, Array]:
        """A free prop's qpos (7,) and qvel (6,)."""
        qa, va = self.room.prop_address(name)
        return self.data.qpos[qa : qa + 7].copy(), self.data.qvel[va : va + 6].copy()

    def prop_velocity(self, name: str) -> Array:
        va = self.room.prop_address(name)[1]
        out: Array = self.data.qvel[va : va + 3].copy()
        return out


def _all_clear(qpos: Array, qvel: Array, roots: npt.NDArray[np.intp]) -> bool:
    """Whether no avatar needs a reset: every qpos finite, every |qvel| <= MAX_SPEED and
    every root slide within MAX_ROOT_TRAVEL. Run twice a step, so without temporaries
    of the room's size: a NaN fails every comparison (min and max propagate it), and a
    non-finite qpos makes its sum non-finite (a finite sum can overflow only past 1e308,
    which `_diverged`'s per-avatar check then finds harmless)."""
    if qvel.size and not (qvel.min() >= -MAX_SPEED and qvel.max() <= MAX_SPEED):
        return False
    if not math.isfinite(qpos.sum()):
        return False
    if roots.size:
        r = qpos[roots]
        return bool(r.min() >= -MAX_ROOT_TRAVEL and r.max() <= MAX_ROOT_TRAVEL)
    return True


def _carry_state(carry: StateMap, old: mujoco.MjData, new: mujoco.MjData) -> None:
    """Write into `new` the state of everything `carry` maps from `old` (positions, the
    rest poses of what is new, velocities, the warm start, applied forces, controls)."""
    (qn, qo), (vn, vo), (an, ao) = carry.qpos, carry.dofs, carry.act
    new.qpos[qn] = old.qpos[qo]
    new.qpos[carry.rest[0]] = carry.rest[1]
    new.qvel[vn] = old.qvel[vo]
    new.qacc_warmstart[vn] = old.qacc_warmstart[vo]
    new.qfrc_applied[vn] = old.qfrc_applied[vo]
    new.ctrl[an] = old.ctrl[ao]


def _root_slides_of(room: RoomModel) -> npt.NDArray[np.intp]:
    """qpos addresses of every avatar's three root slides in a compiled room."""
    starts = [idx.qpos.start for idx in room.avatars.values()]
    if not starts:
        return np.zeros(0, dtype=np.intp)
    out: npt.NDArray[np.intp] = (np.asarray(starts, dtype=np.intp)[:, None] + np.arange(3)).ravel()
    return out
