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

from dataclasses import dataclass

import mujoco
import numpy as np
import numpy.typing as npt

from pliant.shared.avatar import AvatarModel

Array = npt.NDArray[np.float64]

SNAP = 0.02  # [m] soles closer than this to the floor are put on it
_SOLE_BONES = ("Foot", "Toes")


FEET = ("left", "right")


@dataclass(frozen=True)
class Feet:
    """What `FloorFit.measure` reads off one pose, in the world, before any shift.

    soles: (2,) lowest point of each foot's colliders (foot and toes), left then
        right [m]; centres: (2, 3) each foot collider's centre [m]; lowest: the
        lowest point of any collider [m].
    """

    soles: Array
    centres: Array
    lowest: float


class FloorFit:
    """Lowest points of an avatar's colliders, and the root shift that rests it on the floor."""

    def __init__(self, avatar: AvatarModel, snap: float = SNAP) -> None:
        if not (np.isfinite(snap) and snap >= 0.0):
            raise ValueError(f"snap = {snap!r} must be a non-negative length [m]")
        self.snap = snap
        self.model = mujoco.MjModel.from_xml_string(avatar.mjcf)
        self.data = mujoco.MjData(self.model)
        m = self.model
        names = [m.geom(i).name.removesuffix("_geom") for i in range(m.ngeom)]
        kind = m.geom_type
        self._box = np.flatnonzero(kind == mujoco.mjtGeom.mjGEOM_BOX)
        self._cap = np.flatnonzero(kind == mujoco.mjtGeom.mjGEOM_CAPSULE)
        self._sph = np.flatnonzero(
            (kind != mujoco.mjtGeom.mjGEOM_BOX) & (kind != mujoco.mjtGeom.mjGEOM_CAPSULE)
        )
        order = np.concatenate([self._box, self._cap, self._sph])  # where `_low` puts each geom
        slot = np.empty(m.ngeom, dtype=np.int64)
        slot[order] = np.arange(m.ngeom)
        self._foot_slots = [
            slot[[names.index(f"{side}{b}") for b in _SOLE_BONES]] for side in FEET
        ]  # (2,) slots of foot and toes, per foot
        self.foot_geoms = np.array([names.index(f"{side}Foot") for side in FEET])  # (2,)
        self._box_size = m.geom_size[self._box].copy()  # (nb, 3) half sizes
        self._cap_r = m.geom_size[self._cap, 0].copy()
        self._cap_half = m.geom_size[self._cap, 1].copy()
        self._sph_r = m.geom_size[self._sph, 0].copy()

    def _low(self, q: Array) -> Array:
        """(ngeom,) lowest point of each collider [m] at q, boxes then capsules then spheres."""
        m, d = self.model, self.data
        d.qpos[:] = q
        mujoco.mj_kinematics(m, d)
        z = d.geom_xpos[:, 2]
        rz = d.geom_xmat[:, 6:9]  # third rows: the z components of the geom axes
        box = z[self._box] - (np.abs(rz[self._box]) * self._box_size).sum(axis=1)
        cap = z[self._cap] - np.abs(rz[self._cap, 2]) * self._cap_half - self._cap_r
        sph = z[self._sph] - self._sph_r
        out: Array = np.concatenate([box, cap, sph])
        return out

    def lowest(self, q: Array) -> tuple[float, float]:
        """(lowest sole, lowest collider) heights above the floor [m] at joint coordinates q."""
        low = self._low(q)
        sole = min(float(low[s].min()) for s in self._foot_slots)
        return sole, float(low.min())

    def measure(self, q: Array) -> Feet:
        """Both feet's soles and centres, and the lowest collider, at q (one forward kinematics)."""
        low = self._low(q)
        soles = np.array([low[s].min() for s in self._foot_slots])
        centres: Array = self.data.geom_xpos[self.foot_geoms].copy()
        return Feet(soles, centres, float(low.min()))

    def shift_of(self, sole: float, every: float) -> float:
        """Vertical root shift [m] for a pose whose lowest sole and collider are these."""
        s = self.snap
        if sole <= s:
            dz = -sole
        elif sole < 2 * s:
            dz = -(2 * s - sole)
        else:
            dz = 0.0
        return max(dz, -every)

    def shift(self, q: Array) -> float:
        """Vertical root shift [m] for q (see the module doc)."""
        return self.shift_of(*self.lowest(q))
