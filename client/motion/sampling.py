"""Turning a motion source into per-step servo targets and target velocities."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from pliant.client.motion.pose import MotionSource
from pliant.client.motion.qpos_pose import pose_angles
from pliant.client.motion.soles import FloorFit
from pliant.shared.avatar import AvatarModel

Array = npt.NDArray[np.float64]


class TargetStream:
    """Samples a MotionSource at a fixed step into joint targets (nv,) and velocities (nv,).

    Each sample stays on the Euler branch nearest the previous one and every
    hinge unwraps from it (`pose_angles`), before the joint ranges clamp it:
    a turn through +/-180 deg does not make the servo spin the other way
    round, and a hinge held at a limit stays at that limit however far past
    it the performer goes (it never jumps to the opposite one). Velocities
    are central differences over one step of the clamped targets. The root
    height rests the avatar's colliders on the floor (`FloorFit`): soles near
    it on it, nothing inside it. Stepping forward one
    step at a time costs one new sample per step.
    """

    def __init__(self, source: MotionSource, avatar: AvatarModel, timestep: float, t0: float = 0.0):
        self.source = source
        self.avatar = avatar
        self.timestep = timestep
        self.t0 = t0
        self.floor = FloorFit(avatar)
        # t, then q(t-h), q(t), q(t+h) unclamped
        self._window: tuple[float, Array, Array, Array] | None = None

    def _sample(self, t: float, near: Array | None) -> Array:
        q = pose_angles(self.avatar, self.source.pose_at(self.t0 + t), near)
        q[2] += self.floor.shift(self.avatar.clamp(q))
        return q

    def at(self, t: float) -> tuple[Array, Array]:
        """Target and target velocity at time t [s] (relative to the stream's start)."""
        h = self.timestep
        w = self._window
        if w is not None and abs(t - (w[0] + h)) < 1e-9 * max(1.0, abs(t)):
            qa, q = w[2], w[3]
        else:
            near = None if w is None else w[2]
            q = self._sample(t, near)
            qa = self._sample(t - h, q)
        qb = self._sample(t + h, q)
        self._window = (t, qa, q, qb)
        clamp = self.avatar.clamp
        return clamp(q), (clamp(qb) - clamp(qa)) / (2 * h)

    def at_step(self, k: int) -> tuple[Array, Array]:
        return self.at(k * self.timestep)
