"""Writing PD gains into a compiled model's position actuators."""

from __future__ import annotations

import mujoco
import numpy as np
import numpy.typing as npt

Array = npt.NDArray[np.float64]


def set_servo_gains(model: mujoco.MjModel, actuators: slice | Array, kp: Array, kv: Array) -> None:
    """Set position-servo gains in place: force = kp (ctrl - q) - kv qdot.

    actuators: which actuators (a slice or an index array), len(kp) of them.
    Under the `discrete` integrator MuJoCo treats both terms implicitly.
    """
    model.actuator_gainprm[actuators, 0] = kp
    model.actuator_biasprm[actuators, 1] = -kp
    model.actuator_biasprm[actuators, 2] = -kv
