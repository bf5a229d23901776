"""The tracking simulation: one avatar, no contact, high-gain implicit PD.

It answers one question per step: how does the avatar move when it follows
the performer as quickly as the tracking gains allow? Its realised motion is
what the main simulation reproduces in free space (feedforward.py).
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np
import numpy.typing as npt

from pliant.shared.avatar import AvatarModel
from pliant.shared.control.servo import set_servo_gains
from pliant.shared.gains import tracking_gains

Array = npt.NDArray[np.float64]


@dataclass(frozen=True)
class TrackingStep:
    """One tracking step: state before (q, v), state after (q_next, v_next), (nv,) each."""

    q: Array
    v: Array
    v_next: Array
    q_next: Array


class TrackingSimulation:
    """Owns a contact-free MjModel/MjData of one avatar at the tracking gains.

    Args:
        avatar: the built avatar.
        use_target_velocity: add kv_track * (target velocity) to the servo, so
            the servo damps the error velocity rather than the velocity itself
            (beyond the paper: it removes most of the remaining lag).
    """

    def __init__(self, avatar: AvatarModel, *, use_target_velocity: bool = False) -> None:
        self.avatar = avatar
        self.use_target_velocity = use_target_velocity
        self.model = mujoco.MjModel.from_xml_string(avatar.mjcf)
        self.model.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_CONTACT)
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
