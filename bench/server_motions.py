"""The benchmark clients' motions, recorded once as the commands a PLIANT client sends.

The per-avatar tracking simulations run on the clients in the real system:
here each distinct motion is run once through a PLIANT `MethodDriver`
(`record`) and the avatars replay these recordings (`Script`). The motions:
the contact benchmark's hug, hit and slap and the bundled punch clip (the
pairs), a dancer sweeping its arms at shoulder height (`swing`, the crowd),
and the stance the partners hold.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, replace

import numpy as np
import numpy.typing as npt

from pliant.client.driver import MethodDriver
from pliant.client.motion.library import builtin_clip
from pliant.client.motion.pose import MotionSource, Pose
from pliant.client.motion.scripted import Keyframe, KeyframeMotion
from pliant.client.situations import SITUATIONS, STANCE, with_bones
from pliant.shared.avatar import AvatarModel
from pliant.shared.config import UNIT_K_STIFF, Method
from pliant.shared.room.model import Placement

Array = npt.NDArray[np.float64]

PAIR_SITUATIONS = ("hug", "hit", "slap", "punch")
PUNCH_DISTANCE = 0.65  # [m] puncher to partner: the punch lands on its shoulder and chest
PAIR_STAGGER_S = 0.37  # [s] between the starts of pairs that play the same situation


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
