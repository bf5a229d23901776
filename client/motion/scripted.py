"""Scripted motions: the paper's tracking test and keyframed scenes.

Each is a MotionSource (pose_at(t), duration) in the avatar's own frame.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from pliant.client.motion.pose import Pose
from pliant.shared.errors import MotionError
from pliant.shared.rotations import IDENTITY, quat_from_euler
from pliant.shared.skeleton import Skeleton, default_skeleton

Array = npt.NDArray[np.float64]


def hand_reach(skeleton: Skeleton, side: str = "right") -> float:
    """Distance from the shoulder joint to the middle of the hand at T pose [m]."""
    s = skeleton
    lower = float(np.linalg.norm(s.bone(f"{side}LowerArm").offset))
    hand = float(np.linalg.norm(s.bone(f"{side}Hand").offset))
    palm = 0.5 * float(np.linalg.norm(s.bone(f"{side}Hand").tail))
    return lower + hand + palm


@dataclass(frozen=True)
class ShoulderSweep:
    """Section 6.1's input: the right hand moves from the right side to the front at constant speed.

    The right upper arm turns about the vertical (its `rz` hinge) from 0
    (arm out to the right) to +90 deg (arm forward), so that the hand moves
    at `hand_speed`; before and after, the arm is held still.

    Attributes:
        hand_speed: [m/s] of the middle of the hand.
        before: hold before the motion [s].
        after: hold after the motion [s].
        sweep_deg: how far the arm turns [deg].
    """

    skeleton: Skeleton = field(default_factory=default_skeleton)
    hand_speed: float = 5.0
    before: float = 0.5
    after: float = 1.5
    sweep_deg: float = 90.0

    @property
    def angular_speed(self) -> float:
        return self.hand_speed / hand_reach(self.skeleton)

    @property
    def move_time(self) -> float:
        return math.radians(self.sweep_deg) / self.angular_speed

    @property
    def stop_time(self) -> float:
        return self.before + self.move_time

    @property
    def duration(self) -> float:
        return self.stop_time + self.after

    def angle_at(self, t: float) -> float:
        """The input shoulder angle [rad] at time t [s]."""
        u = min(max(t - self.before, 0.0), self.move_time)
        return u * self.angular_speed

    def pose_at(self, t: float) -> Pose:
        root = np.asarray(self.skeleton.bone("hips").offset, dtype=np.float64)
        return Pose(root, {"rightUpperArm": quat_from_euler("z", [self.angle_at(t)])})


@dataclass(frozen=True)
class Keyframe:
    """A pose at a time: bone -> Euler angles [deg] in the bone's hinge order, root offset [m]."""

    t: float
    angles: Mapping[str, Sequence[float]]
    root_offset: tuple[float, float, float] = (0.0, 0.0, 0.0)


def _euler_axes(bone: str) -> str:
    from pliant.shared.joints import ROOT_HINGES, hinges_of

    if bone == "hips":
        return "".join(ROOT_HINGES)
    return "".join(h.axis for h in hinges_of(bone))


def _smooth(u: float) -> float:
    return u * u * (3.0 - 2.0 * u)


@dataclass(frozen=True)
class KeyframeMotion:
    """Poses interpolated between keyframes (smoothstep in time, slerp per bone).

    Angles are given per bone in the order of its hinges (joints.py), in
    degrees; a bone absent from a keyframe is at rest there.
    """

    keyframes: tuple[Keyframe, ...]
    skeleton: Skeleton = field(default_factory=default_skeleton)
    loop: bool = False
    name: str = "keyframes"
    _poses: tuple[Pose, ...] = field(init=False, repr=False, compare=False)
    _bones: tuple[str, ...] = field(init=False, repr=False, compare=False)
    _quats: Array = field(init=False, repr=False, compare=False)  # (K, B, 4)
    _times: Array = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if not self.keyframes:
            raise MotionError("no keyframes", self.name)
        times = [k.t for k in self.keyframes]
        if any(b <= a for a, b in itertools.pairwise(times)) or times[0] != 0.0:
            raise MotionError("keyframe times must start at 0 and increase", self.name)
        root = np.asarray(self.skeleton.bone("hips").offset, dtype=np.float64)
        poses = []
        for k in self.keyframes:
            rots: dict[str, Array] = {}
            for bone, ang in k.angles.items():
                axes = _euler_axes(bone)
                if len(ang) != len(axes):
                    raise MotionError(
                        f"bone {bone!r} needs {len(axes)} angles ({axes}), got {len(ang)}",
                        self.name,
                    )
                rots[bone] = quat_from_euler(axes, np.radians(np.asarray(ang, dtype=np.float64)))
            poses.append(Pose(root + np.asarray(k.root_offset), rots))
        object.__setattr__(self, "_poses", tuple(poses))
        bones = tuple(sorted({b for p in poses for b in p.rotations}))
        object.__setattr__(self, "_bones", bones)
        object.__setattr__(
            self, "_quats", np.array([[p.rotation(b) for b in bones] for p in poses])
        )
        object.__setattr__(self, "_times", np.array(times))

    @property
    def duration(self) -> float:
        return self.keyframes[-1].t

    def pose_at(self, t: float) -> Pose:
        ks = self.keyframes
        if self.loop and self.duration > 0:
            t = t % self.duration
        if t <= 0.0:
            return self._poses[0]
        if t >= ks[-1].t:
            return self._poses[-1]
        i = int(np.searchsorted(self._times, t, side="right")) - 1
        a, b = self._poses[i], self._poses[i + 1]
        u = _smooth((t - ks[i].t) / (ks[i + 1].t - ks[i].t))
        qa, qb = self._quats[i], self._quats[i + 1]  # (B, 4) each
        dot = np.einsum("bj,bj->b", qa, qb)
        qb = qb * np.where(dot < 0, -1.0, 1.0)[:, None]
        th = np.arccos(np.clip(np.abs(dot), -1.0, 1.0))[:, None]  # slerp, vectorised
        small = th < 1e-6
        s = np.where(small, 1.0, np.sin(th))
        wa = np.where(small, 1 - u, np.sin((1 - u) * th) / s)
        wb = np.where(small, u, np.sin(u * th) / s)
        q = wa * qa + wb * qb
        q /= np.linalg.norm(q, axis=1, keepdims=True)
        rots = dict(zip(self._bones, q, strict=True))
        return Pose((1 - u) * a.root_position + u * b.root_position, rots)


def rest_pose(skeleton: Skeleton | None = None) -> Pose:
    s = skeleton or default_skeleton()
    return Pose(np.asarray(s.bone("hips").offset, dtype=np.float64), {"hips": IDENTITY.copy()})
