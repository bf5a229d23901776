"""The server benchmark's rooms: who stands where, plays what, and what their clients send.

- `pairs`: avatars in pairs facing each other close enough to touch: the
  contact benchmark's hug, hit and slap (keyframed, looping) and the bundled
  punch clip, each against a partner holding a stance; pairs of one kind
  start `PAIR_STAGGER_S` apart, and pair origins are `PAIR_SPACING` apart so
  that no two pairs touch.
- `crowd`: a `CROWD_SPACING` grid of dancers sweeping their arms at
  shoulder height (`swing`), neighbours facing opposite ways, each starting
  at its own time: everyone keeps hitting neighbours, the worst case. (Not
  the bundled dance clip: its targets jump where its arms leave the joint
  ranges, by up to 1.5 rad from one step to the next, and its root yaw jumps
  at the loop seam; a lone PLIANT dancer diverged and was reset 11 times in
  2 s.)
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import mujoco
import numpy as np

from pliant.bench.server_motions import PairKind, Script, pair_kinds, record, stance, swing
from pliant.server.command import Command
from pliant.server.simulation import MainSimulation
from pliant.shared.avatar import TIMESTEP, AvatarModel
from pliant.shared.config import Method
from pliant.shared.protocol import Upstream
from pliant.shared.room.model import AvatarEntry, Placement, RoomModel
from pliant.shared.room.scene import Scene

WARMUP = 100  # untimed ticks before each run (the avatars settle on the floor)
PAIR_SPACING = (3.0, 2.5)  # [m] between pair origins along x and y
CROWD_SPACING = 0.5  # [m] between neighbours of the crowd grid
CROWD_YAW = math.atan2(1.0, 2.0)  # [rad] heading of the crowd (the stance's hands point off-grid)
PAIR_STAGGER_S = 0.37  # [s] between the starts of pairs that play the same situation
STANCE_STEPS = 1000  # recorded steps of the stance (then its last command is held)
BATCH = 10  # records per Upstream, as the clients send them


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


def build_room(
    slots: Sequence[Slot],
    scripts: dict[str, Script],
    h: float,
    configure: Callable[[RoomModel], None] | None = None,
    avatar_slots: int = 0,
) -> MainSimulation:
    """A main simulation holding every slot's avatar, each where its first command starts.

    configure: called on the compiled room before it is installed (e.g. to
    try other solver settings on `room.model.opt`).
    avatar_slots: the simulation's capacity in avatar slots (`MainSimulation`'s
    `slots`): those the avatars do not take stay empty, asleep.
    """
    sim = MainSimulation(Scene("bench"), h, slots=avatar_slots)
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
