"""Planted feet on the floor: stance from the input, then each planted leg lowered to it.

`FloorFit` shifts the root so that the lower sole stands on the floor; the
other foot, planted too in the performer's motion, can hover up to 30 mm
(the performer's legs and hips are not the avatar's). Per input frame:

- **Stance** (`stance`): a foot whose sole (after the root shift) is below
  `STANCE_HEIGHT` and whose centre moves slower than `STANCE_SPEED`
  horizontally is planted, as `pliant bench motion` counts it, a little wider;
  so is a foot within `STANCE_NEAR` of a stance (a frame at least: it lands a
  little early and lifts off a little late) and between two stances less than
  `STANCE_GAP` apart.
- **Drop** (`ramped_drops`): a planted foot is to come down by its sole
  height; around a stance the drop ramps at `RAMP_SPEED` at most, before the
  stance (a landing foot is brought down a little early) and after it (a foot
  that lifts off rises from the floor), so that the target stays continuous
  and a foot passes between the floor and its input height quickly.
- **Leg** (`LegPlanter`): damped least-squares steps (at most `ITERATIONS`)
  per leg on MuJoCo's Jacobian of the foot's lowest corner (hip, knee and
  ankle hinges; the corner keeps its horizontal place and the foot its
  orientation as far as `ROTATION_WEIGHT` lets it) move the foot down by its
  drop. Per input frame, not per tick: a full leg solve at every tick was
  tried and tripled the client's time.
- **Smooth corrections** (`smoothing_weights`, used by `sampling.TargetStream`):
  what the legs changed (the planted frame minus the frame as fit to the floor) is
  averaged over the frames within a few `SMOOTHING` and follows a C2 B-spline
  between them, while the performer's own motion keeps its Catmull-Rom spline
  through the frames. The changes are not smooth per frame: a straight leg needs
  0.15 rad of knee for the 9 mm that a hovering foot comes down (the walk's left
  landing: knee corrections 0, 0.04, 0.04, 0.15, 0 rad on consecutive frames), and
  a foot's drop stops ramping in one frame where it reaches the floor. Through
  Catmull-Rom that put up to 400 rad/s^2 into the landing knee's target (90 without
  planting); the x1000 tracking servos lag each joint by its own acceleration over
  its own gain, the lags do not cancel at the foot, and the planted foot rang about
  its target by up to 1.6 mm at the frame rate, in the air (1 mm above the floor,
  no contact in the tracking or the main simulation): the walk's planted main foot
  slid 65 mm/s against its target's 31, the CMU clip's 134 against 98 (`pliant
  bench motion`). Smoothed, the soles of planted targets stand up to 4.6 mm above
  the floor where the legs' change was a one-frame spike (about 2 mm before).
"""

from __future__ import annotations

import math

import mujoco
import numpy as np
import numpy.typing as npt

from pliant.client.motion.soles import FEET
from pliant.shared.avatar import AvatarModel

Array = npt.NDArray[np.float64]

STANCE_HEIGHT = 0.035  # [m] a sole below this (after the root shift) may be planted
STANCE_SPEED = 0.3  # [m/s] ... if its foot moves slower than this horizontally
RAMP_SPEED = 0.5  # [m/s] fastest change of a foot's drop around a stance
STANCE_GAP = 0.1  # [s] a foot off its stance for less than this stays planted
STANCE_NEAR = 0.03  # [s] a foot this close to a stance is brought down (a frame at least)
SMOOTHING = 0.01  # [s] Gaussian width over the frames of the legs' corrections
DAMPING = 1e-4  # [m^2] of the damped least-squares steps
ROTATION_WEIGHT = 0.2  # [m/rad] 1 rad of foot rotation costs as much as 0.2 m of slide
ITERATIONS = 4  # steps per leg and input frame, at most
TOLERANCE = 3e-4  # [m] a foot this close to its goal is left alone
_LEG_BONES = ("UpperLeg", "LowerLeg", "Foot")  # the hinges that move a foot (not the toes)


def stance(soles: Array, speeds: Array) -> npt.NDArray[np.bool_]:
    """Planted feet: soles (..., 2) heights [m] above the floor and horizontal speeds
    (..., 2) [m/s] of the feet -> (..., 2) bool."""
    out: npt.NDArray[np.bool_] = (soles < STANCE_HEIGHT) & (speeds < STANCE_SPEED)
    return out


def smoothing_weights(period: float, width: float = SMOOTHING) -> Array:
    """(2 n + 1,) Gaussian weights of the frames k - n .. k + n (summing to 1) of a
    width [s] at a frame period [s]; n covers three widths, one frame at least."""
    if not (math.isfinite(period) and period > 0 and math.isfinite(width) and width > 0):
        raise ValueError(f"period = {period!r} and width = {width!r} must be positive [s]")
    n = max(1, math.ceil(3.0 * width / period))
    x = period * np.arange(-n, n + 1, dtype=np.float64) / width
    w: Array = np.exp(-0.5 * x * x)
    out: Array = w / w.sum()
    return out


def ramped_drops(goal: Array, times: Array, t: float, sole: Array) -> Array:
    """(2,) drops [m] of the feet at time t [s].

    goal: (n, 2) drop wanted at the input frames around t (the sole height where
    planted, else 0) [m]; times: (n,) those frames' times [s]; sole: (2,) the
    soles' heights at t [m]. The drop is the upper envelope of the goals, each
    falling off at RAMP_SPEED with the time from it, and never more than the
    sole's height (a foot is put on the floor, not into it).
    """
    reach = goal - RAMP_SPEED * np.abs(times - t)[:, None]  # (n, 2)
    out: Array = np.clip(reach.max(axis=0), 0.0, np.maximum(sole, 0.0))
    return out


class LegPlanter:
    """Lowers feet by given drops: damped least-squares steps on each leg's hinges."""

    def __init__(self, avatar: AvatarModel) -> None:
        self.avatar = avatar
        self.model = mujoco.MjModel.from_xml_string(avatar.mjcf)
        self.data = mujoco.MjData(self.model)
        m = self.model
        self.geoms = [  # (2,) geom ids of foot and toes, per foot
            np.array([m.geom(f"{side}{b}_geom").id for b in ("Foot", "Toes")]) for side in FEET
        ]
        for gs in self.geoms:
            if np.any(m.geom_type[gs] != mujoco.mjtGeom.mjGEOM_BOX):
                raise ValueError("LegPlanter needs box colliders on the feet and toes")
        self.legs = [  # (k,) dof indices moving each foot
            np.array(
                [
                    i
                    for i, d in enumerate(avatar.dofs)
                    if d.kind == "hinge" and d.bone in {f"{side}{b}" for b in _LEG_BONES}
                ]
            )
            for side in FEET
        ]
        self._weights = np.array([1.0, 1.0, 1.0, ROTATION_WEIGHT, ROTATION_WEIGHT, ROTATION_WEIGHT])
        self._jacp = np.zeros((3, m.nv))
        self._jacr = np.zeros((3, m.nv))

    def _sole_point(self, foot: int) -> tuple[Array, int]:
        """The lowest corner (3,) [m] of a foot's boxes and the body it belongs to."""
        d = self.data
        best: tuple[Array, int] | None = None
        for g in self.geoms[foot]:
            r = d.geom_xmat[g].reshape(3, 3)
            corner = d.geom_xpos[g] - r @ (np.sign(r[2]) * self.model.geom_size[g])
            if best is None or corner[2] < best[0][2]:
                best = (corner, int(self.model.geom_bodyid[g]))
        assert best is not None
        return best

    def _forward(self, q: Array) -> None:
        d = self.data
        d.qpos[:] = q
        mujoco.mj_kinematics(self.model, d)
        mujoco.mj_comPos(self.model, d)

    def lower(self, q: Array, drops: Array) -> Array:
        """q (nv,) within the joint ranges with each foot's lowest point moved down by
        drops (2,) [m], within `TOLERANCE` where the leg can reach: a new array, the
        root and every joint but the legs' untouched. Each step moves the lowest corner
        down and keeps its horizontal place; the foot's orientation is kept as far as
        `ROTATION_WEIGHT` lets it: a bent leg lowers its foot flat, a straight one tips
        it. A step that would take the foot below its goal is scaled down by what it did
        (a straight leg's Jacobian is near singular; a flat foot that tips a little
        drops a corner more than the linear step said)."""
        out = self.avatar.clamp(q)
        if not np.any(drops > 0.0):
            return out
        m, d = self.model, self.data
        self._forward(out)
        for foot, dofs in enumerate(self.legs):
            if drops[foot] <= 0.0:
                continue
            point, body = self._sole_point(foot)
            goal = float(point[2] - drops[foot])
            for _ in range(ITERATIONS):
                rest = float(point[2]) - goal
                if rest < TOLERANCE:
                    break
                mujoco.mj_jac(m, d, self._jacp, self._jacr, point, body)
                jac = self._weights[:, None] * np.vstack([self._jacp[:, dofs], self._jacr[:, dofs]])
                err = np.array([0.0, 0.0, -rest, 0.0, 0.0, 0.0])  # (6,) weighted
                step = jac.T @ np.linalg.solve(jac @ jac.T + DAMPING * np.eye(6), err)
                base, z0 = out[dofs].copy(), float(point[2])
                for _ in range(4):  # shorten a step that takes the foot below its goal
                    out[dofs] = base + step
                    out = self.avatar.clamp(out)
                    self._forward(out)
                    point, body = self._sole_point(foot)
                    if point[2] > goal - TOLERANCE:
                        break
                    step *= 0.9 * rest / (z0 - float(point[2]))  # by what it did
                else:
                    out[dofs] = base
                    self._forward(out)
                    point, body = self._sole_point(foot)
                    break
        return out
