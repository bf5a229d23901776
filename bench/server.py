"""`pliant bench server`: how fast a room's main simulation runs with N PLIANT avatars.

What is timed is the room's tick without the network: `set_command` for
every avatar (what `Room._apply_records` does with the latest records) and
`MainSimulation.step` (command application, divergence checks, `mj_step`).
The per-avatar tracking simulations run on the clients in the real system:
here each distinct motion is run once through a PLIANT `MethodDriver`
before timing (`tracking_us_per_step` is that cost, per avatar and step)
and the avatars replay these recordings.

Scenarios, each for N = 1, 4, 8, 16, 32 avatars:

- `pairs`: avatars in pairs facing each other close enough to touch: the
  contact benchmark's hug, hit and slap (keyframed, looping) and the bundled
  punch clip, each against a partner holding a stance; pairs of one kind
  start `PAIR_STAGGER_S` apart, and pair origins are `PAIR_SPACING` apart so
  that no two pairs touch (`cross_pair_contacts` counts it: 0).
- `crowd`: a `CROWD_SPACING` grid of dancers sweeping their arms at
  shoulder height (`swing`), neighbours facing opposite ways, each starting
  at its own time: everyone keeps hitting neighbours, the worst case. (Not
  the bundled dance clip: its targets jump where its arms leave the joint
  ranges, by up to 1.5 rad from one step to the next, and its root yaw jumps
  at the loop seam; a lone PLIANT dancer diverged and was reset 11 times in
  2 s.)

Per run (JSON "runs"): `us_per_step` and `realtime_factor` (= timestep /
step wall time) of MainSimulation.step, mean over `STEPS` unpaced ticks
after a warm-up; `tick_us_per_step` adds the set_command calls; and
`lateness_ms` {p50, p99, max} of the same ticks run again paced in real
time like the room's physics thread (deadline += h; sleep until the
deadline; lateness = tick start - deadline; more than STALL_S behind, the
schedule restarts, as the room does). Paced runs use the room's thread
set-up (`on_physics_thread`).

`joins` (JSON "joins"): `JOIN_EVENTS` players join and leave a running
`Room` of `JOIN_ROOM` players, the server's own room with its physics thread,
jitter buffers, background compiles and swaps (no network: the bench's clients
push their recorded commands as Upstream batches from the asyncio side, as
sessions do). `max_lateness_steps` is the worst tick lateness in steps over
the joins (`Room.on_tick`); `control_max_lateness_steps` the same for the room
with nobody joining, as long again; `ticks_late_over_one_step` and
`control_ticks_late_over_one_step` count the ticks more than a step late in
each, `late_causes` says what came before each of them, and `floor_*` is the
same schedule with no work at all (this machine is shared: the room alone has
stalls of its own, and so has a loop that does nothing).

Writes server.json and server.png (realtime factor vs avatars, 1x and 2x lines).
"""

from __future__ import annotations

import asyncio
import gc
import json
import math
import os
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, TypeVar

import mujoco
import numpy as np
import numpy.typing as npt

from pliant.client.driver import MethodDriver
from pliant.client.motion.library import builtin_clip
from pliant.client.motion.pose import MotionSource, Pose
from pliant.client.motion.scripted import Keyframe, KeyframeMotion
from pliant.client.situations import SITUATIONS, STANCE, with_bones
from pliant.server import threads as _threads
from pliant.server.config import RoomConfig
from pliant.server.room import Room, SwapEvent, TickEvent
from pliant.server.simulation import Command, MainSimulation
from pliant.server.snapshot import build_snapshot
from pliant.shared.avatar import TIMESTEP, AvatarModel, build_avatar
from pliant.shared.config import UNIT_K_STIFF, Method
from pliant.shared.protocol import PlayoutStatus, Upstream
from pliant.shared.room.model import AvatarEntry, Placement, RoomModel
from pliant.shared.room.scene import Scene

Array = npt.NDArray[np.float64]

AVATARS = (1, 4, 8, 16, 32)
QUICK_AVATARS = (1, 4, 8)
SCENARIOS = ("pairs", "crowd")
STEPS = 2000  # timed ticks per run (4 s of simulated time at 2 ms)
QUICK_STEPS = 300
WARMUP = 100  # untimed ticks before each run (the avatars settle on the floor)
PAIR_SPACING = (3.0, 2.5)  # [m] between pair origins along x and y
CROWD_SPACING = 0.5  # [m] between neighbours of the crowd grid
CROWD_YAW = math.atan2(1.0, 2.0)  # [rad] heading of the crowd (the stance's hands point off-grid)
PAIR_SITUATIONS = ("hug", "hit", "slap", "punch")
PUNCH_DISTANCE = 0.65  # [m] puncher to partner: the punch lands on its shoulder and chest
PAIR_STAGGER_S = 0.37  # [s] between the starts of pairs that play the same situation
JOIN_ROOM = 12  # avatars in the room while players join and leave
JOIN_EVENTS = 10
JOIN_HOLD_S = 0.25  # [s] a joiner stays, and the pause after it leaves
SWAP_TICKS = 5  # ticks after a swap that count as made late by it (joins report)
STANCE_STEPS = 1000  # recorded steps of the stance (then its last command is held)
STALL_S = 0.25  # [s] a paced loop this far behind restarts its clock (as Room._run)

Clock = Callable[[], float]


# The room's thread set-up (pliant.server.threads), used as is so that lateness is
# measured as the server would see it: the interpreter's switch interval lowered, the
# physics thread's real-time priority (where granted) and timer slack, the compile
# thread's own set-up.
SWITCH_INTERVAL_S = _threads.SWITCH_INTERVAL_S

T = TypeVar("T")


_pacing = threading.local()  # .priority: the running physics thread's PhysicsPriority


def on_physics_thread(fn: Callable[[], T]) -> T:
    """Run fn on a new thread set up like a room's physics thread; return its result.

    Its scheduling is a room's too (real-time where granted, one slot of its own),
    and the paced loops tell it of every tick (`_keep_time`) as Room._loop does, so
    that a run that falls behind real time gives its real-time priority up rather
    than keep a core from everything else for the whole run.
    """
    result: list[T] = []
    error: list[BaseException] = []

    def body() -> None:
        priority = _threads.PhysicsPriority(
            _threads.PHYSICS_REALTIME_PRIORITY, _threads.RealtimeSlots(1)
        )
        priority.start()
        _pacing.priority = priority
        try:
            result.append(fn())
        except BaseException as e:  # re-raised on the caller's thread
            error.append(e)
        finally:
            priority.stop()
            _pacing.priority = None

    interval = sys.getswitchinterval()
    sys.setswitchinterval(min(interval, SWITCH_INTERVAL_S))
    try:
        t = threading.Thread(target=body, name="bench-physics")
        t.start()
        t.join()
    finally:
        sys.setswitchinterval(interval)
    if error:
        raise error[0]
    return result[0]


# --- recorded client commands ---------------------------------------------------------


@dataclass(frozen=True)
class Script:
    """One motion's per-step commands, as a PLIANT client would send them.

    Attributes:
        name: what it plays.
        target: (K, nv) servo targets [rad | m].
        torque: (K, nv) feedforward torques [N m | N].
        velocity: (K, nv) target velocities [rad/s | m/s].
        qpos0: (nv,) where the avatar starts (the tracking simulation's start).
        k_stiff: gain multiplier.
        tracking_s: wall time spent computing it [s].
        period: steps of the motion's loop (1 for one that ends in a hold).
    """

    name: str
    target: Array
    torque: Array
    velocity: Array
    qpos0: Array
    k_stiff: float
    tracking_s: float
    period: int = 1

    @property
    def steps(self) -> int:
        return int(self.target.shape[0])

    def index(self, k: int) -> int:
        """The recorded step to replay at step k: past the end, the last `period` steps loop."""
        n = self.steps
        return k if k < n else n - self.period + (k - n) % self.period


def record(
    avatar: AvatarModel, source: MotionSource, steps: int, name: str, h: float, period: int = 1
) -> Script:
    """Run `source` through a PLIANT MethodDriver for `steps` steps of h [s].

    period: steps of the motion's loop (at most `steps`); 1 for a hold.
    """
    drv = MethodDriver(avatar, Method.PLIANT, source, h)
    nv = avatar.nv
    target, torque, velocity = np.empty((steps, nv)), np.empty((steps, nv)), np.empty((steps, nv))
    t0 = time.perf_counter()
    for k in range(steps):
        cmd = drv.next()
        assert cmd.torque is not None
        target[k], torque[k], velocity[k] = cmd.target, cmd.torque, cmd.target_velocity
    return Script(
        name,
        target,
        torque,
        velocity,
        drv.initial_qpos.copy(),
        UNIT_K_STIFF,  # what drv.next() runs at
        time.perf_counter() - t0,
        min(period, steps),
    )


@dataclass(frozen=True)
class InPlace:
    """A motion with its horizontal root displacement removed (played on the spot)."""

    source: MotionSource

    @property
    def duration(self) -> float:
        return self.source.duration

    def pose_at(self, t: float) -> Pose:
        p = self.source.pose_at(t)
        p0 = self.source.pose_at(0.0).root_position
        root = np.array([p0[0], p0[1], p.root_position[2]])
        return Pose(root, p.rotations)


def _looping(m: MotionSource) -> MotionSource:
    if isinstance(m, KeyframeMotion):
        return replace(m, loop=True)
    return m


@dataclass(frozen=True)
class PairKind:
    """One kind of pair: the actor's motion and where the partner stands (actor frame)."""

    name: str
    actor: MotionSource
    partner: Placement
    period: float  # [s] the actor's loop
    loops: bool = True  # loops from the stance (so it may also start late); else ends held


def pair_kinds(avatar: AvatarModel) -> list[PairKind]:
    """The pairs' motions: the contact benchmark's hug, hit and slap, and the punch clip.

    The situations start and end in the stance, so they loop cleanly; the
    punch clip does not (its last frame is not its first), so it plays once
    and holds its last frame.
    """
    out = []
    for name in PAIR_SITUATIONS:
        if name == "punch":
            clip = builtin_clip("punch", avatar.description.skeleton, loop=False)
            # the clip punches straight ahead; the partner faces it within reach
            partner = Placement(PUNCH_DISTANCE, 0.0, math.pi)
            out.append(PairKind(name, InPlace(clip), partner, float(clip.duration), False))
            continue
        sit = SITUATIONS[name](avatar)
        out.append(PairKind(name, _looping(sit.motion), sit.other, sit.motion.duration))
    return out


def stance(avatar: AvatarModel) -> KeyframeMotion:
    return KeyframeMotion((Keyframe(0.0, STANCE),), avatar.description.skeleton, name="stance")


@dataclass(frozen=True)
class LeadIn:
    """`intro` once, then `cycle` looping (its duration is the cycle's, the loop period)."""

    intro: KeyframeMotion
    cycle: KeyframeMotion

    @property
    def duration(self) -> float:
        return self.cycle.duration

    def pose_at(self, t: float) -> Pose:
        if t < self.intro.duration:
            return self.intro.pose_at(t)
        return self.cycle.pose_at(t - self.intro.duration)


def swing(avatar: AvatarModel) -> LeadIn:
    """Dancing on the spot, arms at shoulder height sweeping round (a 1.6 s loop).

    From the stance the arms rise sideways (0.4 s); then, looping, the right
    arm sweeps forward across the body while the left swings back and the
    torso turns with them, back to wide, and the mirror image: the hands
    sweep a circle of about 0.75 m radius, past every neighbour on a 0.5 m grid.
    """
    wide = with_bones(
        STANCE,
        rightUpperArm=[5, 0, -5],
        leftUpperArm=[-5, 0, 5],
        rightLowerArm=[15, 0],
        leftLowerArm=[-15, 0],
    )
    right = with_bones(
        wide,
        rightUpperArm=[5, 0, 105],
        leftUpperArm=[-5, 0, 45],
        spine=[20, 0, 0],
        chest=[15, 0, 0],
    )
    left = with_bones(
        wide,
        leftUpperArm=[-5, 0, -105],
        rightUpperArm=[5, 0, -45],
        spine=[-20, 0, 0],
        chest=[-15, 0, 0],
    )
    skel = avatar.description.skeleton
    intro = KeyframeMotion((Keyframe(0.0, STANCE), Keyframe(0.4, wide)), skel, name="swing-in")
    frames = [(0.0, wide), (0.4, right), (0.8, wide), (1.2, left), (1.6, wide)]
    cycle = KeyframeMotion(tuple(Keyframe(t, a) for t, a in frames), skel, loop=True, name="swing")
    return LeadIn(intro, cycle)


# --- layouts ----------------------------------------------------------------------------


@dataclass(frozen=True)
class Slot:
    """One avatar of a run: its room entry, the script it plays and when it starts.

    Until tick `delay` the avatar holds the stance (the "stance" script);
    then it plays its script from the start. Every script that is delayed
    starts from the stance at rest, so the hand-over is seamless; avatars
    then act at different phases without ever starting inside each other.
    """

    entry: AvatarEntry
    script: str
    delay: int = 0


def _grid(n: int) -> list[tuple[int, int]]:
    cols = max(1, math.ceil(math.sqrt(n)))
    return [(i % cols, i // cols) for i in range(n)]


def pairs_layout(
    avatar: AvatarModel, n: int, kinds: Sequence[PairKind], h: float, first_id: int = 1
) -> list[Slot]:
    """n avatars in pairs (an odd one out acts alone), pair origins PAIR_SPACING apart.

    Player ids first_id, first_id + 1 are the first pair's actor and partner, and so on.
    """
    slots: list[Slot] = []
    for p, (i, j) in enumerate(_grid(math.ceil(n / 2))):
        kind = kinds[p % len(kinds)]
        x0, y0 = i * PAIR_SPACING[0], j * PAIR_SPACING[1]
        # pairs of one kind start at different times, so contacts spread over the run
        delay = round(((p // len(kinds)) * PAIR_STAGGER_S) % kind.period / h) if kind.loops else 0
        pid = first_id + len(slots)
        actor = AvatarEntry(pid, avatar, Method.PLIANT, Placement(x0, y0, 0.0))
        slots.append(Slot(actor, kind.name, delay))
        if len(slots) < n:
            o = kind.partner
            place = Placement(x0 + o.x, y0 + o.y, o.yaw)
            slots.append(Slot(AvatarEntry(pid + 1, avatar, Method.PLIANT, place), "stance"))
    return slots


def crowd_layout(avatar: AvatarModel, n: int, script: str, period: float, h: float) -> list[Slot]:
    """n dancers on a CROWD_SPACING grid.

    Neighbours face opposite ways (a checkerboard), all turned by
    `CROWD_YAW` from the grid so that nobody's hands start inside a
    neighbour (side by side at 0.5 m, two stances' hands would overlap).
    They start from the stance within half a loop of each other.
    """
    slots = []
    golden = 0.5 * (3.0 - math.sqrt(5.0))  # spreads the start times evenly
    for k, (i, j) in enumerate(_grid(n)):
        yaw = CROWD_YAW + (math.pi if (i + j) % 2 else 0.0)
        place = Placement(i * CROWD_SPACING, j * CROWD_SPACING, yaw)
        delay = round(0.5 * ((k * golden) % 1.0) * period / h)
        slots.append(Slot(AvatarEntry(k + 1, avatar, Method.PLIANT, place), script, delay))
    return slots


# --- running a room ---------------------------------------------------------------------


def build_room(
    slots: Sequence[Slot],
    scripts: dict[str, Script],
    h: float,
    configure: Callable[[RoomModel], None] | None = None,
) -> MainSimulation:
    """A main simulation holding every slot's avatar, each where its first command starts.

    configure: called on the compiled room before it is installed (e.g. to
    try other solver settings on `room.model.opt`).
    """
    sim = MainSimulation(Scene("bench"), h)
    room = sim.plan(add=[s.entry for s in slots])
    if configure is not None:
        configure(room)
    sim.swap(room)
    for s in slots:
        first = scripts["stance" if s.delay > 0 else s.script]
        sim.reset_avatar(s.entry.player_id, first.qpos0)
    mujoco.mj_forward(sim.model, sim.data)
    return sim


def send(sim: MainSimulation, slots: Sequence[Slot], scripts: dict[str, Script], k: int) -> None:
    """Hand every avatar its command for tick k (as the room does with the latest records)."""
    for s in slots:
        i = k - s.delay
        sc = scripts[s.script] if i >= 0 else scripts["stance"]
        i = sc.index(i if i >= 0 else k)
        cmd = Command.check(s.entry.avatar, sc.target[i], sc.torque[i], sc.k_stiff, sc.velocity[i])
        sim.set_command(s.entry.player_id, cmd)


@dataclass
class Timing:
    """Per-tick figures of one run.

    Attributes:
        send_s: (steps,) wall time of the set_command calls of a tick [s].
        step_s: (steps,) wall time of MainSimulation.step [s].
        step_cpu_s: CPU time of the ticking thread in all the steps [s] (unlike wall
            time, not inflated while other processes hold the cores).
        lateness_s: (steps,) paced runs only: how late each tick started [s].
        ncon: (steps,) contacts after each step.
        cross: contacts between avatars that belong to different groups (pairs).
        resets: avatars put back on their target after diverging.
    """

    send_s: Array
    step_s: Array
    step_cpu_s: float
    lateness_s: Array | None
    ncon: npt.NDArray[np.int64]
    cross: int = 0
    resets: int = 0

    @property
    def tick_s(self) -> Array:
        out: Array = self.send_s + self.step_s
        return out


def _keep_time(now: float, sleep_s: float) -> None:
    """Tell this physics thread's scheduling of a tick (as Room._loop does); a no-op
    on a thread that `on_physics_thread` did not start."""
    priority = getattr(_pacing, "priority", None)
    if priority is not None:
        priority.tick(now, sleep_s)


def run_ticks(
    sim: MainSimulation,
    slots: Sequence[Slot],
    scripts: dict[str, Script],
    steps: int,
    *,
    paced: bool,
    groups: dict[int, int] | None = None,
    start: int = 0,
    clock: Clock = time.perf_counter,
    sleep: Callable[[float], None] = time.sleep,
) -> Timing:
    """Run `steps` ticks, unpaced (as fast as possible) or paced in real time.

    A tick is what the room's physics thread does: hand every avatar its
    command (set_command), then MainSimulation.step. Paced, the loop keeps
    the room's schedule: deadline += h, sleep until the deadline, and a tick's
    lateness is its start minus its deadline; more than STALL_S behind, the
    schedule restarts (as Room does, rather than catching up in a burst).

    groups: player id -> group (pair) id; contacts between groups are counted.
    start: the scripts' step of the first tick.
    """
    h = sim.timestep
    send_s, step_s = np.empty(steps), np.empty(steps)
    late = np.empty(steps) if paced else None
    ncon = np.empty(steps, dtype=np.int64)
    cross = 0
    owner = None
    if groups is not None:
        gp = sim.room.geom_player
        owner = np.array([groups.get(int(p), -1) if p >= 0 else -1 for p in gp])
    cpu = 0.0
    gc.collect()
    deadline = clock()
    for k in range(steps):
        t0 = clock()
        if late is not None:
            late[k] = t0 - deadline
        send(sim, slots, scripts, start + k)
        t1 = clock()
        c1 = time.thread_time()
        sim.step()
        cpu += time.thread_time() - c1
        t2 = clock()
        send_s[k], step_s[k] = t1 - t0, t2 - t1
        d = sim.data
        ncon[k] = d.ncon
        if owner is not None and d.ncon:
            g1 = owner[d.contact.geom1[: d.ncon]]
            g2 = owner[d.contact.geom2[: d.ncon]]
            cross += int(np.count_nonzero((g1 >= 0) & (g2 >= 0) & (g1 != g2)))
        if late is not None:
            deadline += h
            now = clock()
            _keep_time(now, deadline - now)
            if now < deadline:
                sleep(deadline - now)
            elif now - deadline > STALL_S:
                deadline = now
    return Timing(send_s, step_s, cpu, late, ncon, cross, sum(sim.resets.values()))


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


def paced_floor(
    steps: int,
    h: float,
    clock: Clock = time.perf_counter,
    sleep: Callable[[float], None] = time.sleep,
) -> Array:
    """The machine's floor: `steps` ticks of the room's schedule that do no work.

    The same loop as a paced `run_ticks` (deadline += h, sleep until the deadline,
    restart the schedule more than STALL_S behind) with nothing in the tick, so its
    lateness is what the OS and the interpreter alone cost a thread woken every h.
    -> the lateness of every tick [s].
    """
    late = np.empty(steps)
    gc.collect()
    deadline = clock()
    for k in range(steps):
        now = clock()
        late[k] = now - deadline
        deadline += h
        _keep_time(now, deadline - now)
        if now < deadline:
            sleep(deadline - now)
        elif now - deadline > STALL_S:
            deadline = now
    return late


# --- the benchmark ----------------------------------------------------------------------


@dataclass
class Workload:
    """Everything a run needs: the avatar, the recorded scripts and their periods."""

    avatar: AvatarModel
    h: float
    scripts: dict[str, Script] = field(default_factory=dict)
    kinds: list[PairKind] = field(default_factory=list)
    crowd: str = "swing"  # the crowd's script
    crowd_period: float = 0.0  # [s] its loop

    def tracking_us_per_step(self) -> float:
        n = sum(s.steps for s in self.scripts.values())
        return 1e6 * sum(s.tracking_s for s in self.scripts.values()) / max(n, 1)


def prepare(avatar: AvatarModel, steps: int, h: float = TIMESTEP) -> Workload:
    """Record every script long enough for the warm-up, any delay and `steps` timed ticks."""
    w = Workload(avatar, h)
    w.kinds = pair_kinds(avatar)
    steps += WARMUP  # and the longest delay (at most a period) on top
    for kind in w.kinds:
        n = steps + round(kind.period / h) + 1
        period = round(kind.period / h) if kind.loops else 1
        w.scripts[kind.name] = record(avatar, kind.actor, n, kind.name, h, period)
    source = swing(avatar)
    w.crowd_period = float(source.duration)
    n = steps + round(w.crowd_period / h) + 1
    w.scripts[w.crowd] = record(avatar, source, n, w.crowd, h, round(w.crowd_period / h))
    # the stance settles within a second; it is held (replayed) after that
    w.scripts["stance"] = record(avatar, stance(avatar), STANCE_STEPS, "stance", h)
    return w


def layout(w: Workload, scenario: str, n: int) -> list[Slot]:
    if scenario == "pairs":
        return pairs_layout(w.avatar, n, w.kinds, w.h)
    if scenario == "crowd":
        return crowd_layout(w.avatar, n, w.crowd, w.crowd_period, w.h)
    raise ValueError(f"unknown scenario {scenario!r}")


def _ms(x: Array) -> dict[str, float]:
    return {
        "p50": 1e3 * float(np.percentile(x, 50)),
        "p99": 1e3 * float(np.percentile(x, 99)),
        "max": 1e3 * float(np.max(x)),
    }


def measure(
    w: Workload,
    scenario: str,
    n: int,
    steps: int,
    configure: Callable[[RoomModel], None] | None = None,
    paced: bool = True,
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
    run_ticks(sim, slots, w.scripts, warmup, paced=False)
    t = run_ticks(sim, slots, w.scripts, steps, paced=False, groups=groups, start=warmup)
    step_s, tick_s = float(np.mean(t.step_s)), float(np.mean(t.tick_s))
    out: dict[str, Any] = {
        "scenario": scenario,
        "avatars": n,
        "us_per_step": 1e6 * step_s,
        "realtime_factor": w.h / step_s,
        "lateness_ms": None,
        "timestep": w.h,
        "steps": steps,
        "step_ms": _ms(t.step_s),
        "step_cpu_us": 1e6 * t.step_cpu_s / steps,
        "set_command_us": 1e6 * float(np.mean(t.send_s)),
        "tick_us_per_step": 1e6 * tick_s,
        "tick_realtime_factor": w.h / tick_s,
        "contacts_mean": float(np.mean(t.ncon)),
        "contacts_max": int(np.max(t.ncon)),
        "resets": t.resets,
        "snapshot_us": 1e6 * snapshot_s(sim),
    }
    if scenario == "pairs":
        out["cross_pair_contacts"] = t.cross
    if paced:
        sim = build_room(slots, w.scripts, w.h, configure)
        run_ticks(sim, slots, w.scripts, warmup, paced=False)
        p = on_physics_thread(
            lambda: run_ticks(sim, slots, w.scripts, steps, paced=True, start=warmup)
        )
        assert p.lateness_s is not None
        out["lateness_ms"] = _ms(p.lateness_s)
        out["paced_tick_us_per_step"] = 1e6 * float(np.mean(p.tick_s))
        out["paced_resets"] = p.resets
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


RECORD_PLAYERS = 16
RECORD_TICKS = 600


def record_path(
    avatar: AvatarModel, players: int = RECORD_PLAYERS, ticks: int = RECORD_TICKS
) -> dict[str, Any]:
    """What the room's tick pays per player for its records, the step aside.

    A Room (not started: this thread plays its tick) with `players` full-mode
    players whose clients keep 20 steps ahead in batches of 10, so that the
    jitter buffers are in steady playout; `Room._apply_records` (jitter
    buffer pop, clamps, set_command) is timed alone, tick by tick.
    """
    room = Room("bench-records", Scene("bench"))

    async def join_all() -> list[Any]:
        return [await room.join(f"p{k}", avatar, Method.PLIANT, "full") for k in range(players)]

    joined = asyncio.run(join_all())
    targets = np.zeros((10, avatar.nv))
    batch = Upstream(0, targets, np.ones(10), np.zeros_like(targets))
    sent, now, total, timed = 0, 0.0, 0.0, 0
    for k in range(ticks):
        while sent <= room.sim.tick + 20:
            msg = replace(batch, first_step=sent)
            for p in joined:
                room.push(p.player_id, msg, now)
            sent += 10
        t0 = time.perf_counter()
        room._apply_records(now)  # the tick's record path, as the physics thread runs it
        if k >= ticks // 3:  # after the buffers settled
            total += time.perf_counter() - t0
            timed += 1
        now += room.config.timestep
        room.sim.tick += 1
    playing = sum(p.status is PlayoutStatus.PLAYING for p in joined)
    return {
        "players": players,
        "us_per_tick": 1e6 * total / timed,
        "us_per_player": 1e6 * total / timed / players,
        "playing": playing,
    }


ROOM_FEED_AHEAD = 20  # [steps] a bench client's records run this far ahead of its clock
ROOM_FEED_PERIOD_S = 0.005  # how often the bench clients look whether a batch is due
ROOM_SETTLE_S = 1.0  # [s] before timing: every jitter buffer settles on its lag
BATCH = 10  # records per Upstream, as the clients send them


def upstream(slot: Slot, scripts: dict[str, Script], first: int, n: int = BATCH) -> Upstream:
    """The batch a client of `slot` sends for its steps first .. first + n - 1 (what
    `send` hands the simulation directly, as records)."""
    rows = []
    for k in range(first, first + n):
        i = k - slot.delay
        sc = scripts[slot.script] if i >= 0 else scripts["stance"]
        rows.append((sc, sc.index(i if i >= 0 else k)))
    return Upstream(
        first,
        np.array([sc.target[i] for sc, i in rows]),
        np.array([sc.k_stiff for sc, _ in rows]),
        np.array([sc.torque[i] for sc, i in rows]),
        np.array([sc.velocity[i] for sc, i in rows]),
    )


def joins(
    w: Workload,
    base: int = JOIN_ROOM,
    events: int = JOIN_EVENTS,
    hold_s: float = JOIN_HOLD_S,
) -> dict[str, Any]:
    """Players join and leave a running `Room`, the server's own (no network).

    The room holds `base` players in `pairs` whose clients send their recorded
    commands as Upstream batches (BATCH records, ROOM_FEED_AHEAD steps ahead of
    their own clocks) from the asyncio side, as sessions do; the room's physics
    thread plays them through the jitter buffers. `events` times a player joins
    (`Room.join`: the compile on the background thread, the swap at a tick
    boundary), sends the stance for hold_s and leaves (`Room.leave`), hold_s before
    the next one. Every tick from just before the first join until 0.1 s after the
    last leave counts (`Room.on_tick`); then the same room runs as long again with
    nobody joining (the control), and the floor loop as in the report's other runs.
    """
    h = w.h
    slots = pairs_layout(w.avatar, base + 1, w.kinds, h)
    joiner = Slot(slots[base].entry, "stance")
    slots = slots[:base]
    spawns = [s.entry.placement for s in slots] + [joiner.entry.placement]
    room = Room("bench-joins", Scene("bench"), RoomConfig(timestep=h), spawns=spawns)
    ticks: list[TickEvent] = []
    swap_ticks: list[int] = []
    swap_s: list[float] = []
    recording = threading.Event()

    def on_tick(e: TickEvent) -> None:
        if recording.is_set():
            ticks.append(e)

    def on_swap(e: SwapEvent) -> None:
        swap_ticks.append(e.tick)
        swap_s.append(e.seconds)

    room.on_tick(on_tick)
    room.on_swap(on_swap)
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
    lat = np.array([e.lateness for e in joins_t])
    work = np.array([e.end - e.start for e in joins_t])
    c_lat = np.array([e.lateness for e in control_t])
    c_work = np.array([e.end - e.start for e in control_t])
    floor = on_physics_thread(lambda: paced_floor(len(joins_t), h))
    near = {t + d for t in swap_ticks for d in range(1, SWAP_TICKS + 1)}
    other = [e.lateness for e in joins_t if e.tick not in near] or [0.0]
    return {
        "driver": "room",
        "max_lateness_steps": float(lat.max()) / h,
        "max_lateness_steps_away_from_swaps": max(other) / h,
        "control_max_lateness_steps": float(c_lat.max()) / h,
        "ticks_late_over_one_step": int((lat > h).sum()),
        "control_ticks_late_over_one_step": int((c_lat > h).sum()),
        "late_causes": late_causes(lat, work, h),
        "control_late_causes": late_causes(c_lat, c_work, h),
        "longest_tick_ms": 1e3 * float(work.max()),
        "control_longest_tick_ms": 1e3 * float(c_work.max()),
        "median_tick_ms": 1e3 * float(np.median(work)),
        "floor_max_lateness_steps": float(floor.max()) / h,
        "floor_ticks_late_over_one_step": int((floor > h).sum()),
        "floor_lateness_ms": _ms(floor),
        "timed_ticks": len(joins_t),
        "lateness_ms": _ms(lat),
        "control_lateness_ms": _ms(c_lat),
        "room_avatars": base,
        "joins": events,
        "leaves": events,
        "join_ms": {"mean": 1e3 * float(np.mean(join_s)), "max": 1e3 * max(join_s)},
        "swap_ms": {"mean": 1e3 * float(np.mean(swap_s)), "max": 1e3 * max(swap_s)},
        "ticks": len(ticks),
        "resets": sum(room.sim.resets.values()),
        "physics_realtime": bool(room.metrics.physics_realtime),
    }


def solver_settings(model: mujoco.MjModel) -> dict[str, Any]:
    """The model options that decide the step's cost (for the report)."""
    o = model.opt
    return {
        "integrator": mujoco.mjtIntegrator(o.integrator).name,
        "solver": mujoco.mjtSolver(o.solver).name,
        "cone": mujoco.mjtCone(o.cone).name,
        "iterations": int(o.iterations),
        "tolerance": float(o.tolerance),
        "ls_iterations": int(o.ls_iterations),
        "noslip_iterations": int(o.noslip_iterations),
        "disableflags": int(o.disableflags),
        "enableflags": int(o.enableflags),
    }


def run(
    out_dir: Path,
    quick: bool = False,
    avatars: Sequence[int] | None = None,
    steps: int | None = None,
    scenarios: Sequence[str] = SCENARIOS,
    timestep: float = TIMESTEP,
    join_events: int = JOIN_EVENTS,
    join_room: int = JOIN_ROOM,
    join_hold_s: float = JOIN_HOLD_S,
    log: Callable[[str], None] | None = None,
) -> dict[str, Any]:
    """The whole benchmark; writes out_dir/server.json and out_dir/server.png.

    quick: N = 1, 4, 8 and QUICK_STEPS ticks (unless avatars / steps say otherwise).
    join_events: join/leave cycles of the joins test (0 skips it; "joins" is then null).
    """
    ns = tuple(avatars) if avatars else (QUICK_AVATARS if quick else AVATARS)
    steps = steps or (QUICK_STEPS if quick else STEPS)
    t0 = time.perf_counter()
    w = prepare(build_avatar(), steps, timestep)
    if log is not None:
        log(f"recorded the clients' commands in {time.perf_counter() - t0:.1f} s")
    runs = []
    for scenario in scenarios:
        for n in ns:
            r = measure(w, scenario, n, steps)
            runs.append(r)
            if log is not None:
                log(
                    f"{scenario:<6} {n:>3} avatars: step {r['us_per_step']:6.0f} us "
                    f"({r['realtime_factor']:5.2f}x), tick {r['tick_us_per_step']:6.0f} us, "
                    f"late p99 {r['lateness_ms']['p99']:.2f} ms"
                )
    join = None
    if join_events > 0:
        join = joins(w, base=join_room, events=join_events, hold_s=join_hold_s)
    records = record_path(w.avatar)
    report: dict[str, Any] = {
        "runs": runs,
        "joins": join,
        "records": records,
        "timestep": w.h,
        "tracking_us_per_step": w.tracking_us_per_step(),
        "settings": solver_settings(MainSimulation(Scene("bench"), w.h).model),
        "cpus": _cpus(),
    }
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "server.json").write_text(json.dumps(report, indent=2))
    plot(out_dir / "server.png", runs)
    return report


def _cpus() -> int:

    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1


def plot(path: Path, runs: Sequence[dict[str, Any]]) -> None:
    """Realtime factor vs avatars per scenario (step solid, whole tick dashed), 1x and 2x lines."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.5, 4.2))
    for i, scenario in enumerate(dict.fromkeys(r["scenario"] for r in runs)):
        rs = sorted((r for r in runs if r["scenario"] == scenario), key=lambda r: r["avatars"])
        ns = [r["avatars"] for r in rs]
        colour = f"C{i}"
        ax.plot(ns, [r["realtime_factor"] for r in rs], "o-", color=colour, label=scenario)
        if all("tick_realtime_factor" in r for r in rs):
            ax.plot(
                ns,
                [r["tick_realtime_factor"] for r in rs],
                "--",
                color=colour,
                lw=1,
                alpha=0.7,
                label=f"{scenario}, with set_command",
            )
    ax.axhline(1.0, color="k", lw=1, label="1x real time")
    ax.axhline(2.0, color="0.4", lw=1, ls=":", label="2x real time")
    ax.set_xscale("log", base=2)
    ax.set_yscale("log")
    sizes = sorted({r["avatars"] for r in runs})
    ax.set_xticks(sizes, [str(n) for n in sizes])
    ax.set_xlabel("avatars in the room")
    ax.set_ylabel("realtime factor (timestep / step time)")
    h = runs[0].get("timestep", TIMESTEP) if runs else TIMESTEP
    ax.set_title(f"Main simulation step, PLIANT, {1e3 * h:g} ms step, {_cpus()} CPUs")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


# appended to bench/server.py
