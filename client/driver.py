"""One avatar's per-step commands from a motion source, for any of the four methods.

What a client (or the server, for a thin client) computes each step: the
servo target, and for PLIANT the feedforward torque from its own tracking
simulation. The main simulation that consumes them may be local or remote.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from pliant.client.motion.pose import MotionSource
from pliant.client.motion.sampling import TargetStream
from pliant.shared.avatar import AvatarModel
from pliant.shared.config import Method, check_k_stiff
from pliant.shared.control.tracker import PliantTracker

Array = npt.NDArray[np.float64]


@dataclass(frozen=True)
class StepCommand:
    """target (nv,), torque (nv,) or None, k_stiff, target_velocity (nv,)."""

    step: int
    target: Array
    torque: Array | None
    k_stiff: float
    target_velocity: Array


class MethodDriver:
    """Samples the motion and, for PLIANT, runs the tracking simulation."""

    def __init__(
        self,
        avatar: AvatarModel,
        method: Method,
        source: MotionSource,
        timestep: float,
        *,
        use_target_velocity: bool = False,
        k_stiff: float = 1.0,
    ) -> None:
        self.avatar = avatar
        self.method = method
        self.stream = TargetStream(source, avatar, timestep)
        self.k_stiff = check_k_stiff(k_stiff)
        self.tracker = (
            PliantTracker(avatar, use_target_velocity=use_target_velocity)
            if method is Method.PLIANT
            else None
        )
        self.step_index = 0
        q0, _ = self.stream.at(0.0)
        if self.tracker is not None:
            self.tracker.reset(q0)
        self.initial_qpos = q0

    def next(self) -> StepCommand:
        """The command for the next step."""
        k = self.step_index
        q, qd = self.stream.at_step(k)
        torque = None
        if self.tracker is not None:
            rec = self.tracker.step(q, self.k_stiff, qd)
            torque = rec.torque
        self.step_index += 1
        return StepCommand(k, q, torque, self.k_stiff, qd)

    @property
    def tracking_qpos(self) -> Array | None:
        """The tracking simulation's current state (PLIANT only)."""
        if self.tracker is None:
            return None
        out: Array = self.tracker.tracking.data.qpos.copy()
        return out
