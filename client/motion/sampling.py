"""Turning a motion source into per-step servo targets and target velocities."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from pliant.client.motion.plant import (
    RAMP_SPEED,
    STANCE_GAP,
    STANCE_HEIGHT,
    STANCE_NEAR,
    LegPlanter,
    ramped_drops,
    smoothing_weights,
    stance,
)
from pliant.client.motion.pose import (
    FramedSource,
    MotionSource,
    Pose,
    bspline_weights,
    catmull_rom_weights,
)
from pliant.client.motion.qpos_pose import pose_angles
from pliant.client.motion.soles import FloorFit
from pliant.shared.avatar import AvatarModel

Array = npt.NDArray[np.float64]

_FRAMES_KEPT = 8  # converted input frames cached, at least (a monotonic reader needs 4)
#: [m] how far above the floor the frames put a sole that stands on it: between frames the
#: spline (in joint space) dips a planted sole up to about 1 mm; from the floor itself
#: that took the tracking simulation's foot into it, and the x1000 contact there parted it
#: from the main simulation (the walk: 138 resets), where per-step fitting had none.
CLEARANCE = 0.001
_ON_FRAME = 1e-9  # [frames] a time this close to a frame is that frame


@dataclass(frozen=True)
class _Fitted:
    """One input frame (or live pose) with its root shifted onto the floor.

    q: (nv,) unclamped joint coordinates; c: (nv,) the same clamped to the ranges;
    soles: (2,) the feet's soles above the floor [m]; centres: (2, 3) feet centres [m].
    """

    q: Array
    c: Array
    soles: Array
    centres: Array


class _Cache(dict[int, Any]):
    """Per-frame results kept for the frames near the reader (the farthest go first)."""

    def __init__(self, size: int) -> None:
        super().__init__()
        self.size = size

    def put(self, k: int, value: Any) -> None:
        if len(self) >= self.size:
            del self[max(self, key=lambda j: abs(j - k))]
        self[k] = value


class TargetStream:
    """Samples a MotionSource at a fixed step into joint targets (nv,) and velocities (nv,).

    Each sample stays on the Euler branch nearest the previous one and every
    hinge unwraps from it (`pose_angles`), before the joint ranges clamp it:
    a turn through +/-180 deg does not make the servo spin the other way
    round, and a hinge held at a limit stays at that limit however far past
    it the performer goes (it never jumps to the opposite one). Velocities
    are central differences over one step of the clamped targets. The root
    height rests the avatar's colliders on the floor (`FloorFit`): soles near
    it on it, nothing inside it; then each planted foot is put on the floor
    by its own leg (`plant`: stance from the input, a damped least-squares
    step per leg), unless `plant=False`.

    The input is converted once per input frame, not once per step. A
    `FramedSource` (a clip, a BVH, a three-point track; 60 to 120 Hz against
    a 500 Hz step) is converted, fit to the floor and planted at its own
    frames only, and the steps in between are a Catmull-Rom spline through
    those frames as fit to the floor (unclamped) plus a C2 cubic B-spline
    through what planting changed in the legs, averaged over the frames
    (`plant.smoothing_weights`): without planting, at a frame time the target
    is exactly that of converting the frame, and velocities stay continuous
    across frames; the legs' changes are smoothed because they are not smooth
    per frame (see `plant`: through Catmull-Rom they made the planted feet of
    the tracking simulation ring about their targets). Between frames a
    planted sole may dip about a millimetre below the floor or rise above it
    (the spline is in joint space); the feet's contacts engage only 1 mm
    inside a surface (`FOOT_MARGIN`), so such a dip does not touch it, and a
    deeper one lifts the root (`_kept_above`). The drops of the feet ramp
    around a stance, over the frames within `RAMP_SPEED` reach. Any other source
    (live VMC) is sampled at every step, and a pose it returns again (the same
    object: the input has not changed) is not converted again; its stance comes from
    the pose before it, its drops ramp causally. `per_step=True` samples a framed
    source at every step too (the reference the framed path is tested against, with
    `plant=False`). A framed source with `frame_qpos(k)` (joint coordinates of frame
    k, as three-point's IK solves them) is read through it: no Euler round trip.
    """

    def __init__(
        self,
        source: MotionSource,
        avatar: AvatarModel,
        timestep: float,
        t0: float = 0.0,
        *,
        per_step: bool = False,
        plant: bool = True,
    ):
        self.source = source
        self.avatar = avatar
        self.timestep = timestep
        self.t0 = t0
        self.floor = FloorFit(avatar)
        self.planter = LegPlanter(avatar) if plant else None
        self.framed: FramedSource | None = (
            source if isinstance(source, FramedSource) and not per_step else None
        )
        self._reach = 0  # frames on each side whose stance reaches a frame's drops
        self._gap = 0  # frames: stances closer than this are one
        self._near = 1  # frames: a foot this close to a stance comes down
        self._smoothing = np.ones(1)  # (2 n + 1,) weights of the legs' changes, frames k-n..k+n
        if self.framed is not None:
            p = self.framed.frame_period
            if not (math.isfinite(p) and p > 0):
                raise ValueError(f"frame period = {p!r} must be positive [s]")
            if plant:
                self._near = max(1, round(STANCE_NEAR / p))
                self._reach = math.ceil(STANCE_HEIGHT / RAMP_SPEED / p) + self._near
                self._gap = max(2, math.ceil(STANCE_GAP / p))
                self._smoothing = smoothing_weights(p)
        n = len(self._smoothing) // 2
        kept = max(_FRAMES_KEPT, 2 * (self._reach + self._gap + self._near + n) + 12)
        self._frames = _Cache(kept)  # input frame -> unclamped q (nv,)
        self._fitted = _Cache(kept)  # input frame -> _Fitted
        self._stances = _Cache(kept)  # input frame -> (2,) planted feet
        self._goals = _Cache(kept)  # input frame -> (2,) drop wanted [m]
        self._planted = _Cache(kept)  # input frame -> unclamped q (nv,), feet planted
        self._changes = _Cache(kept)  # input frame -> (nv,) the legs' change, smoothed
        self._last: tuple[Pose, Array] | None = None  # the last pose converted, its q
        # frame k, then the frames k-1..k+2 fit to the floor (4, nv) and the legs' changes
        self._segment: tuple[int, Array, Array] | None = None
        # the last live pose: its time [s], fitted frame, drops [m] and final q
        self._live: tuple[float, _Fitted, Array, Array] | None = None
        # t, then q(t) clamped, q(t+h) unclamped and clamped
        self._window: tuple[float, Array, Array, Array] | None = None

    def _fit(self, q: Array) -> _Fitted:
        """q (nv,) unclamped with its root shifted to rest the colliders on the floor."""
        c = self.avatar.clamp(q)
        feet = self.floor.measure(c)
        c0 = CLEARANCE
        dz = self.floor.shift_of(float(feet.soles.min()) - c0, feet.lowest - c0)
        q = q.copy()
        q[2] += dz
        c[2] += dz
        centres = feet.centres
        centres[:, 2] += dz
        return _Fitted(q, c, feet.soles + dz, centres)

    def on_floor(self, q: Array) -> Array:
        """q (nv,) with its root shifted as the stream shifts a frame's (feet not planted)."""
        return self._fit(q).q

    def _lowered(self, f: _Fitted, drops: Array) -> Array:
        """f's unclamped q with the legs moved so that each foot comes down by drops (2,)."""
        if self.planter is None or not np.any(drops > 1e-5):
            return f.q
        c = self.planter.lower(f.c, drops)
        out = f.q.copy()
        for dofs in self.planter.legs:
            out[dofs] = c[dofs]
        return out

    def _convert(self, pose: Pose, near: Array | None) -> Array:
        """Unclamped joint coordinates (nv,) of a pose (no floor fit yet)."""
        last = self._last
        if last is not None and last[0] is pose:
            return last[1]  # the same input again: same answer, whatever `near`
        q = pose_angles(self.avatar, pose, near)
        self._last = (pose, q)
        return q

    def _sample(self, t: float, near: Array | None) -> Array:
        if self.framed is not None:
            return self._spline(t)
        pose = self.source.pose_at(self.t0 + t)
        last, live = self._last, self._live
        if last is not None and last[0] is pose and live is not None:
            return live[3]  # the same live pose: the same targets, floor included
        f = self._fit(self._convert(pose, near))
        drops = np.zeros(2)
        if live is not None and self.planter is not None:
            t_prev, prev, drops_prev, _ = live
            dt = abs(t - t_prev)
            speeds = np.full(2, np.inf)
            if dt > 0:
                speeds = np.linalg.norm((f.centres - prev.centres)[:, :2], axis=1) / dt
            above = np.maximum(f.soles - CLEARANCE, 0.0)
            goal = np.where(stance(f.soles, speeds), above, 0.0)
            step = RAMP_SPEED * dt
            drops = np.clip(np.clip(goal, drops_prev - step, drops_prev + step), 0.0, above)
        q = self._lowered(f, drops)
        self._live = (t, f, drops, q)
        return q

    def _frame(self, k: int) -> Array:
        """Input frame k converted (cached), continuing from a neighbour already converted."""
        q = self._frames.get(k)
        if q is None:
            assert self.framed is not None
            direct = getattr(self.framed, "frame_qpos", None)
            if direct is not None:  # joint coordinates already (three-point's IK)
                q = np.array(direct(k), dtype=np.float64)
            else:
                near = self._frames.get(k - 1)
                if near is None:
                    near = self._frames.get(k + 1)
                if near is None and self._frames:
                    # continue from the nearest frame converted, through the frames
                    # between: a frame converted on its own may start on another Euler
                    # branch (a looping clip's frames before 0 are its last ones)
                    j = min(self._frames, key=lambda i: abs(i - k))
                    s = 1 if k > j else -1
                    for i in range(j + s, k, s):
                        self._frame(i)
                    near = self._frames.get(k - s)
                q = self._convert(self.framed.frame_pose(k), near)
            self._frames.put(k, q)
        return q

    def _fit_frame(self, k: int) -> _Fitted:
        f = self._fitted.get(k)
        if f is None:
            f = self._fit(self._frame(k))
            self._fitted.put(k, f)
        return f

    def _stance(self, k: int) -> npt.NDArray[np.bool_]:
        """(2,) whether each foot is planted at frame k (`plant.stance`, central speeds)."""
        g = self._stances.get(k)
        if g is None:
            assert self.framed is not None
            f, a, b = self._fit_frame(k), self._fit_frame(k - 1), self._fit_frame(k + 1)
            speeds = np.linalg.norm((b.centres - a.centres)[:, :2], axis=1) / (
                2 * self.framed.frame_period
            )
            g = stance(f.soles, speeds)
            self._stances.put(k, g)
        return g

    def _goal(self, k: int) -> Array:
        """(2,) the drop frame k wants [m]: a foot planted at k or within `STANCE_NEAR`
        of it (a frame at least: landing or lifting off, it reaches the floor a little
        early, leaves it a little late, so that the smoothing of the legs' changes
        does not leave it above the floor), or between two stances less than
        `STANCE_GAP` apart (a foot hovering about `STANCE_HEIGHT` would otherwise bob
        up and down), comes down to the floor, another not at all."""
        g = self._goals.get(k)
        if g is None:
            m = self._near
            near = np.any([self._stance(k + j) for j in range(-m, m + 1)], axis=0)
            g = self._gap
            if g > 0 and not near.all():  # a lift shorter than STANCE_GAP is no lift
                before = np.any([self._stance(k - j) for j in range(m + 1, g + 1)], axis=0)
                after = np.any([self._stance(k + j) for j in range(m + 1, g + 1)], axis=0)
                near = near | (before & after)
            g = np.where(near, np.maximum(self._fit_frame(k).soles - CLEARANCE, 0.0), 0.0)
            self._goals.put(k, g)
        return g

    def _planted_frame(self, k: int) -> Array:
        """Frame k fit to the floor, its planted feet on it (unclamped q, cached)."""
        q = self._planted.get(k)
        if q is None:
            assert self.framed is not None
            qk = self._frame(k)  # converted first: its neighbours continue from it
            del qk
            f = self._fit_frame(k)
            if self.planter is None:
                q = f.q
            else:
                js = range(k - self._reach, k + self._reach + 1)
                goals = np.array([self._goal(j) for j in js])  # (n, 2)
                p = self.framed.frame_period
                times = p * np.arange(-self._reach, self._reach + 1, dtype=np.float64)
                q = self._lowered(f, ramped_drops(goals, times, 0.0, f.soles - CLEARANCE))
            self._planted.put(k, q)
        return q

    def _change(self, k: int) -> Array:
        """(nv,) what planting changes in frame k's legs, averaged over the frames around
        it (`plant.smoothing_weights`; cached)."""
        c = self._changes.get(k)
        if c is None:
            w = self._smoothing
            n = len(w) // 2
            c = np.zeros(self.avatar.nv)
            if self.planter is not None:
                for j, wj in enumerate(w, start=k - n):
                    c += wj * (self._planted_frame(j) - self._fit_frame(j).q)
            self._changes.put(k, c)
        return c

    def _spline(self, t: float) -> Array:
        """Unclamped q (nv,) at stream time t [s]: a Catmull-Rom spline through the four
        input frames around it as fit to the floor, plus a cubic B-spline through the
        legs' smoothed changes at those frames (a new array)."""
        assert self.framed is not None
        x = (self.t0 + t) / self.framed.frame_period
        k = math.floor(x)
        if x - k > 1.0 - _ON_FRAME:
            k += 1
        u = x - k
        if u < _ON_FRAME:
            u = 0.0
        seg = self._segment
        if seg is None or seg[0] != k:
            self._planted_frame(k)  # converted first: its neighbours continue from it
            ks = (k - 1, k, k + 1, k + 2)
            fitted = np.stack([self._fit_frame(j).q for j in ks])  # (4, nv)
            changes = np.stack([self._change(j) for j in ks])  # (4, nv)
            seg = self._segment = (k, fitted, changes)
        out: Array = catmull_rom_weights(u) @ seg[1]
        if self.planter is not None:
            out += bspline_weights(u) @ seg[2]
        return self._kept_above(out)

    def _kept_above(self, q: Array) -> Array:
        """q (nv,) with its root lifted so that no collider is below the floor (in place).

        The frames stand on the floor, but the spline between them is in joint space:
        a foot that comes down fast (the run lands at 1.2 m/s down, 2 m/s forward, on
        30 Hz frames) dips up to 4 mm under it between two frames. The tracking
        simulation's foot then hits the floor early and its friction holds it 25 mm
        behind its target, which it catches up at 3 m/s in the first steps of the
        stance: the run's planted main foot slid 195 mm/s against the target's 146.
        One forward kinematics per step; the lift is continuous in time (it is
        the dip itself) and zero whenever nothing dips."""
        low = self.floor.lowest(self.avatar.clamp(q))[1]
        if low < 0.0:
            q[2] -= low
        return q

    def at(self, t: float) -> tuple[Array, Array]:
        """Target and target velocity at time t [s] (relative to the stream's start)."""
        h = self.timestep
        w = self._window
        clamp = self.avatar.clamp
        if w is not None and abs(t - (w[0] + h)) < 1e-9 * max(1.0, abs(t)):
            ca, q, c = w[1], w[2], w[3]  # the last step's clamped q(t), then q(t+h) both ways
        else:
            near = None if w is None else w[2]
            q = self._sample(t, near)
            ca, c = clamp(self._sample(t - h, q)), clamp(q)
        qb = self._sample(t + h, q)
        cb = clamp(qb)
        self._window = (t, c, qb, cb)
        return c.copy(), (cb - ca) / (2 * h)

    def at_step(self, k: int) -> tuple[Array, Array]:
        return self.at(k * self.timestep)
