"""The performer's side of PLIANT: tracking simulation plus feedforward, one record per step.

A client owns a `PliantTracker`; each step it turns the performer's target
into a `TrackingRecord` (targets, feedforward torque, k_stiff) for the main
simulation, which may run elsewhere (the room server).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from pliant.shared.avatar import AvatarModel
from pliant.shared.config import UNIT_K_STIFF, KStiff
from pliant.shared.control.feedforward import FeedforwardSolver
from pliant.shared.control.tracking import TrackingSimulation

Array = npt.NDArray[np.float64]


@dataclass(frozen=True)
class TrackingRecord:
    """What the main simulation needs for one step of one avatar.

    Attributes:
        step: the tracking simulation's step index.
        target: (nv,) servo targets [rad | m], root first.
        torque: (nv,) feedforward torque [N m | N].
        k_stiff: gain multiplier, checked where it entered.
        q: (nv,) the tracking simulation's state before the step (what the
            main simulation reproduces in free space).
    """

    step: int
    target: Array
    torque: Array
    k_stiff: KStiff
    q: Array


class PliantTracker:
    """Tracking simulation + feedforward solver for one avatar."""

    def __init__(self, avatar: AvatarModel, *, use_target_velocity: bool = False) -> None:
        self.avatar = avatar
        self.tracking = TrackingSimulation(avatar, use_target_velocity=use_target_velocity)
        self.solver = FeedforwardSolver(avatar)
        self.step_index = 0

    @property
    def timestep(self) -> float:
        return self.tracking.timestep

    def reset(self, q: Array, v: Array | None = None) -> None:
        self.tracking.reset(q, v)

    def step(
        self,
        target: Array,
        k_stiff: KStiff = UNIT_K_STIFF,
        target_velocity: Array | None = None,
        main_target: Array | None = None,
    ) -> TrackingRecord:
        """Advance the tracking simulation one step and return the main simulation's record.

        target, target_velocity: (nv,) what the tracking simulation follows; k_stiff:
        checked by whoever made it (a KStiff); main_target: (nv,) the target the main
        simulation's servos get (default `target`), e.g. `target` on the wire's grid."""
        target = np.asarray(target, dtype=np.float64)
        main = target if main_target is None else np.asarray(main_target, dtype=np.float64)
        ts = self.tracking.step(target, target_velocity)
        tau = self.solver.torque(ts.q, ts.v, ts.v_next, main, k_stiff)
        rec = TrackingRecord(self.step_index, main.copy(), tau, k_stiff, ts.q)
        self.step_index += 1
        return rec
