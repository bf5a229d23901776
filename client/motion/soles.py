"""Targets on the floor: the root height that puts the avatar's colliders on it, never in it.

Retargeting fits the floor to joints and bone ends; the avatar stands on its
foot colliders, whose corners dip below the floor when a foot pitches or
rolls (11 to 66 mm on the bundled clips, `pliant bench motion`). The
tracking simulation sees the floor at x1000 gains, so a target inside it
is a push of kilonewtons. `FloorFit` measures the colliders of a target
pose (forward kinematics of the avatar's own model) and shifts the root
vertically:

- a sole within `snap` of the floor (or below it) is put on it: the lower
  foot then stands on the floor at height 0, as a planted foot does;
- between `snap` and `2 snap` the shift fades out linearly, and above
  that (a jump, a swing) the target is left alone: flight stays flight;
- whatever the feet do, no collider ends below the floor (a hand or a knee
  on the ground in a cartwheel lifts the body instead).
The shift is continuous in the pose, so the targets stay continuous.
"""

from __future__ import annotations

import mujoco
import numpy as np
import numpy.typing as npt

from pliant.shared.avatar import AvatarModel

Array = npt.NDArray[np.float64]

SNAP = 0.02  # [m] soles closer than this to the floor are put on it
_SOLE_BONES = ("Foot", "Toes")


class FloorFit:
    """Lowest points of an avatar's colliders, and the root shift that rests it on the floor."""

    def __init__(self, avatar: AvatarModel, snap: float = SNAP) -> None:
        if not (np.isfinite(snap) and snap >= 0.0):
            raise ValueError(f"snap = {snap!r} must be a non-negative length [m]")
        self.snap = snap
        self.model = mujoco.MjModel.from_xml_string(avatar.mjcf)
        self.data = mujoco.MjData(self.model)
        m = self.model
        names = [m.geom(i).name for i in range(m.ngeom)]
        self._sole = np.array([n.removesuffix("_geom").endswith(_SOLE_BONES) for n in names])
        self._type = m.geom_type.copy()
        self._size = m.geom_size.copy()

    def lowest(self, q: Array) -> tuple[float, float]:
        """(lowest sole, lowest collider) heights above the floor [m] at joint coordinates q."""
        m, d = self.model, self.data
        d.qpos[:] = q
        mujoco.mj_kinematics(m, d)
        z = d.geom_xpos[:, 2]
        rz = d.geom_xmat[:, 6:9]  # third rows: the z components of the geom axes
        size = self._size
        low = np.empty(m.ngeom)
        box = self._type == mujoco.mjtGeom.mjGEOM_BOX
        cap = self._type == mujoco.mjtGeom.mjGEOM_CAPSULE
        sph = ~(box | cap)
        low[box] = z[box] - (np.abs(rz[box]) * size[box]).sum(axis=1)
        low[cap] = z[cap] - np.abs(rz[cap, 2]) * size[cap, 1] - size[cap, 0]
        low[sph] = z[sph] - size[sph, 0]
        return float(low[self._sole].min()), float(low.min())

    def shift(self, q: Array) -> float:
        """Vertical root shift [m] for q (see the module doc)."""
        sole, every = self.lowest(q)
        s = self.snap
        if sole <= s:
            dz = -sole
        elif sole < 2 * s:
            dz = -(2 * s - sole)
        else:
            dz = 0.0
        return max(dz, -every)
