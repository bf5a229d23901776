"""The feedforward torque that makes the main simulation follow the tracking simulation.

For a step from state (q, v) to velocity v_next of the tracking
simulation, the torque is

    tau = ID_main(q, v, (v_next - v) / h) - PD_main(q, v)

where ID_main is MuJoCo's inverse dynamics (`mj_inverse`) on a copy of the
*main* model that holds, like the tracking simulation, the avatar and the
floor (`floor_model`; the floor's reaction to the step is then left out of
tau, since the main simulation's floor supplies it), with the `invdiscrete`
flag so that it inverts the `discrete` integrator's implicit PD exactly, and
PD_main the main servo's explicit force. Applied in the main simulation together with its own PD,
the main simulation then takes exactly the tracking simulation's step when
it is in the same state (checked to ~1e-12 rad).

Two definitions that do not work (measured, see docs/mujoco-notes): the
tracking servo's own force (`qfrc_actuator`), which under an implicit
integrator is only the explicit estimate; and adding that force on top of
the main PD, which counts the PD twice.

Gravity: the avatar's bodies carry gravity compensation (gravcomp), which
mj_inverse counts as a passive force and so leaves out of tau; the main
simulation then evaluates gravity at its own state. Without that, the low
main gains (P/I = 30 s^-2) are weaker than gravity's pull on the torso and
a long hold drifts off the tracking simulation.

The first six entries are the root's wrench (three forces [N], three
torques [N m]), which no joint can produce: the paper's waist servo, a hand
of god, supplies it.
"""

from __future__ import annotations

import mujoco
import numpy as np
import numpy.typing as npt

from pliant.shared.avatar import AvatarModel
from pliant.shared.config import UNIT_K_STIFF, KStiff
from pliant.shared.control.pd import pd_force
from pliant.shared.control.servo import set_servo_gains
from pliant.shared.control.tracking import floor_model
from pliant.shared.gains import stiffened

Array = npt.NDArray[np.float64]


class FeedforwardSolver:
    """Owns a copy of the main model (the avatar on the floor) used for inverse dynamics."""

    def __init__(self, avatar: AvatarModel) -> None:
        self.avatar = avatar
        self.model = floor_model(avatar)
        self.model.opt.enableflags |= int(mujoco.mjtEnableBit.mjENBL_INVDISCRETE)
        self.data = mujoco.MjData(self.model)
        self._k_stiff = 0.0
        self.kp, self.kv = avatar.kp.copy(), avatar.kv.copy()
        self._set_k_stiff(1.0)

    def _set_k_stiff(self, k: float) -> None:
        if k != self._k_stiff:
            self.kp, self.kv = stiffened(self.avatar.kp, self.avatar.kv, k)
            set_servo_gains(self.model, slice(None), self.kp, self.kv)
            self._k_stiff = k

    def torque(
        self, q: Array, v: Array, v_next: Array, target: Array, k_stiff: KStiff = UNIT_K_STIFF
    ) -> Array:
        """The feedforward torque tau (nv,) for one tracking step (see module doc).

        Args:
            q, v: tracking state before the step, (nv,) [rad | m], [rad/s | m/s].
            v_next: tracking velocity after the step, (nv,).
            target: the servo target of this step, (nv,).
            k_stiff: the main gains' multiplier (checked where it entered).
        """
        self._set_k_stiff(k_stiff)
        d = self.data
        d.qpos[:] = q
        d.qvel[:] = v
        d.qacc[:] = (v_next - v) / self.model.opt.timestep
        d.ctrl[:] = target
        mujoco.mj_inverse(self.model, d)
        out: Array = d.qfrc_inverse - pd_force(self.kp, self.kv, target, q, v)
        return out
