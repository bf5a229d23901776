"""Targets on the floor: both planted soles on it, no collider in it.

Retargeting fits the floor to joints and bone ends; the avatar stands on its
foot colliders, whose corners dip below the floor when a foot pitches or
rolls (11 to 66 mm on the bundled clips, `pliant bench motion`). The
tracking simulation sees the floor at x1000 gains, so a target inside it
is a push of kilonewtons. `FloorFit.fit` measures the colliders of a target
pose (forward kinematics of the avatar's own model) and moves it:

- each foot's sole height s is mapped to `rest_height(s)`: a sole within
  `snap` of the floor (or below it) is put on it, as a planted foot is;
  between `snap` and `snap + fade` the height rises linearly from 0 to
  snap + fade (twice as fast as the source's foot), and above that (a jump,
  a swing) it is left alone: flight stays flight;
- the lower foot gets there by a vertical shift of the root, the higher one
  (the second planted foot, which a root shift alone leaves hovering: up to
  30 mm on the bundled clips) by moving its leg: a damped least-squares step
  of hip, knee and ankle that lowers the foot without turning it or moving
  it horizontally. A leg is only ever lowered, never lifted;
- whatever the feet do, no collider ends below the floor (a hand or a knee
  on the ground in a cartwheel lifts the body instead).
Every correction is continuous in the pose, so the targets stay continuous.
"""

from __future__ import annotations

import mujoco
import numpy as np
import numpy.typing as npt

from pliant.shared.avatar import AvatarModel

Array = npt.NDArray[np.float64]

SNAP = 0.02  # [m] soles closer than this to the floor are put on it
#: [m] above SNAP, soles rise from the floor to their own height over this (a steeper
#: rise, 0.01, brought a landing foot down fast enough to clamp the run's feedforward)
FADE = 0.02
LEG_ITERATIONS = 8  # Gauss-Newton steps of the leg's correction (a bent knee: within 0.01 mm)
#: [rad] the most a leg's hinges move in one step of its correction: the least squares
#: are damped by (error / (2 LEG_STEP))^2, so that a stretched knee asked to reach stays
#: put while a bent one converges in a few steps
LEG_STEP = 0.1
#: [rad] the most a leg's correction moves any of its hinges: a foot that only a large
#: change of the leg would bring down (a stretched or rolled leg: the bundled dance's
#: right knee went 0.5 -> 0 rad for 25 mm) is brought down part of the way instead,
#: the whole correction scaled down, so that the targets stay continuous
LEG_REACH = 0.15
_SOLE_BONES = ("Foot", "Toes")
_SIDES = ("left", "right")
_LEG_BONES = ("UpperLeg", "LowerLeg", "Foot")


def rest_height(s: Array | float, snap: float = SNAP, fade: float = FADE) -> Array:
    """Where a sole at height s [m] above the floor is put (see the module doc)."""
    s = np.asarray(s, dtype=np.float64)
    rise = (s - snap) * (snap + fade) / fade
    out: Array = np.where(s <= snap, 0.0, np.where(s < snap + fade, rise, s))
    return out


class FloorFit:
    """Lowest points of an avatar's colliders, and the root and leg moves that rest it."""

    def __init__(self, avatar: AvatarModel, snap: float = SNAP) -> None:
        if not (np.isfinite(snap) and snap >= 0.0):
            raise ValueError(f"snap = {snap!r} must be a non-negative length [m]")
        self.snap = snap
        self.avatar = avatar
        self.model = mujoco.MjModel.from_xml_string(avatar.mjcf)
        self.data = mujoco.MjData(self.model)
        m = self.model
        names = [m.geom(i).name.removesuffix("_geom") for i in range(m.ngeom)]
        # (2, ngeom): the colliders of each foot's sole (foot and toes)
        self._feet = np.array([[n in (s + "Foot", s + "Toes") for n in names] for s in _SIDES])
        self._type = m.geom_type.copy()
        self._size = m.geom_size.copy()
        self._foot_body = [int(m.body(s + "Foot").id) for s in _SIDES]
        # per side, the DoFs of the leg (hip, knee, ankle) that lower its foot
        leg_bones = [{s + b for b in _LEG_BONES} for s in _SIDES]
        self._legs = [
            np.array([i for i, d in enumerate(avatar.dofs) if d.bone in bones])
            for bones in leg_bones
        ]
        self._jacp = np.zeros((3, m.nv))
        self._jacr = np.zeros((3, m.nv))

    def _lows(self, q: Array) -> Array:
        """(ngeom,) lowest point of every collider [m] at joint coordinates q."""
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
        return low

    def soles(self, q: Array) -> Array:
        """(2,) left and right sole heights above the floor [m] at q."""
        low = self._lows(q)
        return np.array([low[f].min() for f in self._feet])

    def lowest(self, q: Array) -> tuple[float, float]:
        """(lowest sole, lowest collider) heights above the floor [m] at joint coordinates q."""
        low = self._lows(q)
        return float(low[self._feet.any(axis=0)].min()), float(low.min())

    def shift(self, q: Array) -> float:
        """Vertical root shift [m] that rests the lower foot (see the module doc)."""
        sole, every = self.lowest(q)
        return max(float(rest_height(sole, self.snap)) - sole, -every)

    def fit(self, q: Array) -> Array:
        """q (nv,) moved to rest on the floor: root shifted, the higher leg lowered.

        q may lie outside the joint ranges (a stream keeps it unclamped to unwrap
        from it): the kinematics use its clamp, and a leg hinge held at a limit
        is not moved."""
        clamp = self.avatar.clamp
        out = q.copy()
        s0 = self.soles(clamp(q))
        dz = self.shift(clamp(q))
        out[2] += dz
        want = rest_height(s0, self.snap)  # (2,)
        hi = int(np.argmax(s0))
        if s0[hi] - s0[1 - hi] > 1e-9:  # the lower foot is placed by the root already
            self._lower_leg(out, hi, float(want[hi]))
        every = self.lowest(clamp(out))[1]
        if every < 0.0:  # a leg lowered into the floor elsewhere (never by much): lift all
            out[2] -= every
        return out

    def _lower_leg(self, q: Array, side: int, height: float) -> None:
        """Move the leg of `side` (in place) until its sole is at most `height` [m]."""
        m, d = self.model, self.data
        lo, hi = self.avatar.limits
        legs = self._legs[side]
        start = q[legs].copy()
        for _ in range(LEG_ITERATIONS):
            qc = self.avatar.clamp(q)
            s = float(self.soles(qc)[side])
            err = height - s
            if err > -1e-5:  # at or below its place: lowering only
                break
            free = legs[(q[legs] > lo[legs]) & (q[legs] < hi[legs])]
            if free.size == 0:
                break
            mujoco.mj_comPos(m, d)
            mujoco.mj_jacBody(m, d, self._jacp, self._jacr, self._foot_body[side])
            jac = np.vstack([self._jacp[:, free], self._jacr[:, free]])  # (6, k)
            rhs = np.array([0.0, 0.0, err, 0.0, 0.0, 0.0])
            damping = (err / (2 * LEG_STEP)) ** 2 + 1e-12
            a = jac @ jac.T + damping * np.eye(6)
            q[free] += jac.T @ np.linalg.solve(a, rhs)
        moved = q[legs] - start
        reach = float(np.abs(moved).max(initial=0.0))
        if reach > LEG_REACH:
            q[legs] = start + moved * (LEG_REACH / reach)
