"""The tracking simulation: one avatar on the room's floor, high-gain implicit PD.

It answers one question per step: how does the avatar move when it follows
the performer as quickly as the tracking gains allow? Its realised motion is
what the main simulation reproduces away from other avatars and props
(feedforward.py).

It sees the floor (the scene's own, `floor_model`) and nothing else: the
ground's reaction is then part of the step the feedforward reproduces, and
the main simulation, whose floor pushes the same way in the same state,
follows it with the floor as closely as without (`pliant bench motion`:
1e-8 rad RMS on the bundled walk, dance and run; 0.02 to 0.08 before, when
the tracker held the feet where the main floor stopped them).

Its own body does not collide with itself, here as in the main simulation
(`shared/avatar.py`, `_excluded_pairs`): real clips put a hand 10 cm inside
the hips (the CMU clip), and a tracker at x1000 gains pressed against its
own body gave the main simulation torques it could not reproduce open-loop
(563 resets over that clip, measured); with self-contacts in the main
simulation only, the two parted by 0.03 to 0.07 rad RMS on the clips whose
targets touch the own body (the punch, the CMU clip). Without them in
either: 5e-5 to 6e-5 rad.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np
import numpy.typing as npt

from pliant.shared.avatar import AvatarModel
from pliant.shared.control.servo import set_servo_gains
from pliant.shared.gains import tracking_gains
from pliant.shared.room.scene import Scene, add_scene

Array = npt.NDArray[np.float64]


@dataclass(frozen=True)
class TrackingStep:
    """One tracking step: state before (q, v), state after (q_next, v_next), (nv,) each."""

    q: Array
    v: Array
    v_next: Array
    q_next: Array


def floor_model(avatar: AvatarModel) -> mujoco.MjModel:
    """The avatar alone on the room's floor (an empty scene: floor and light, no props)."""
    spec = avatar.spec()
    for g in spec.geoms:
        g.conaffinity = 0  # the floor (contype and conaffinity 1) touches them, nothing else
    add_scene(spec, Scene())
    return spec.compile()


class TrackingSimulation:
    """Owns an MjModel/MjData of one avatar on the floor at the tracking gains.

    Args:
        avatar: the built avatar.
        use_target_velocity: add kv_track * (target velocity) to the servo, so
            the servo damps the error velocity rather than the velocity itself
            (beyond the paper: it removes most of the remaining lag).
    """

    def __init__(self, avatar: AvatarModel, *, use_target_velocity: bool = False) -> None:
        self.avatar = avatar
        self.use_target_velocity = use_target_velocity
        self.model = floor_model(avatar)
        self.kp, self.kv = tracking_gains(avatar.kp, avatar.kv, avatar.gains.tracking_scale)
        set_servo_gains(self.model, slice(None), self.kp, self.kv)
        self.data = mujoco.MjData(self.model)
        self.reset(avatar.rest_qpos())

    @property
    def timestep(self) -> float:
        return float(self.model.opt.timestep)

    def reset(self, q: Array, v: Array | None = None) -> None:
        """Put the avatar at state (q, v) (v defaults to rest)."""
        mujoco.mj_resetData(self.model, self.data)
        self.data.qpos[:] = q
        self.data.qvel[:] = 0.0 if v is None else v
        mujoco.mj_forward(self.model, self.data)

    def step(self, target: Array, target_velocity: Array | None = None) -> TrackingStep:
        """Advance one step toward target (nv,) [rad | m]; target_velocity (nv,) is optional."""
        d = self.data
        q, v = d.qpos.copy(), d.qvel.copy()
        d.ctrl[:] = target
        if self.use_target_velocity and target_velocity is not None:
            d.qfrc_applied[:] = self.kv * target_velocity
        else:
            d.qfrc_applied[:] = 0.0
        mujoco.mj_step(self.model, d)
        return TrackingStep(q, v, d.qvel.copy(), d.qpos.copy())
