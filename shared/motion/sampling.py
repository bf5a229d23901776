"""Turning a motion source into per-step servo targets and target velocities."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from pliant.shared.avatar import AvatarModel
from pliant.shared.motion.pose import MotionSource

Array = npt.NDArray[np.float64]


class TargetStream:
    """Samples a MotionSource at a fixed step into joint targets (nv,) and velocities (nv,).

    Each sample stays on the Euler branch nearest the previous one, and
    unlimited hinges (the root's yaw, pitch, roll) unwrap, so that a turn
    through +/-180 deg does not make the servo spin the other way round.
    Velocities are central differences over one step.
    """

    def __init__(self, source: MotionSource, avatar: AvatarModel, timestep: float, t0: float = 0.0):
        self.source = source
        self.avatar = avatar
        self.timestep = timestep
        self.t0 = t0
        self._last: Array | None = None
        self._cache: dict[tuple[float, bytes | None], Array] = {}

    def _sample(self, t: float, near: Array | None) -> Array:
        key = (t, None if near is None else near.tobytes())
        q = self._cache.get(key)
        if q is None:
            q = self.avatar.pose_to_qpos(self.source.pose_at(t), near)
            if len(self._cache) > 6:
                self._cache.pop(next(iter(self._cache)))
            self._cache[key] = q
        return q.copy()

    def at(self, t: float) -> tuple[Array, Array]:
        """Target and target velocity at time t [s] (relative to the stream's start)."""
        h = self.timestep
        q = self._sample(self.t0 + t, self._last)
        qa = self._sample(self.t0 + t - h, q)
        qb = self._sample(self.t0 + t + h, q)
        self._last = q
        return q, (qb - qa) / (2 * h)

    def at_step(self, k: int) -> tuple[Array, Array]:
        return self.at(k * self.timestep)
