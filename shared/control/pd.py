"""PD control as pure functions over arrays."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

Array = npt.NDArray[np.float64]


def pd_force(kp: Array, kv: Array, target: Array, q: Array, v: Array) -> Array:
    """Explicit PD force kp (target - q) - kv v, per DoF.

    Units follow the DoF: [N] and [m] for slides, [N m] and [rad] for hinges.
    Shapes: all (n,). This is what a MuJoCo position actuator with gains kp,
    kv produces at the current state, before the integrator's implicit terms.
    """
    out: Array = kp * (target - q) - kv * v
    return out
