"""Turning a motion source into per-step servo targets and target velocities."""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from pliant.client.motion.pose import FramedSource, MotionSource, Pose, catmull_rom_weights
from pliant.client.motion.qpos_pose import pose_angles
from pliant.client.motion.soles import FloorFit
from pliant.shared.avatar import AvatarModel

Array = npt.NDArray[np.float64]

_FRAMES_KEPT = 8  # converted input frames cached (a monotonic reader needs 4)
_ON_FRAME = 1e-9  # [frames] a time this close to a frame is that frame


class TargetStream:
    """Samples a MotionSource at a fixed step into joint targets (nv,) and velocities (nv,).

    Each sample stays on the Euler branch nearest the previous one and every
    hinge unwraps from it (`pose_angles`), before the joint ranges clamp it:
    a turn through +/-180 deg does not make the servo spin the other way
    round, and a hinge held at a limit stays at that limit however far past
    it the performer goes (it never jumps to the opposite one). Velocities
    are central differences over one step of the clamped targets. The root
    height rests the avatar's colliders on the floor (`FloorFit`): soles near
    it on it, nothing inside it.

    The input is converted once per input frame, not once per step. A
    `FramedSource` (a clip, a BVH, a three-point track; 60 to 120 Hz against
    a 500 Hz step) is converted at its own frames only, and the steps in
    between are a Catmull-Rom spline through the converted joint coordinates
    (unclamped), then fit to the floor at every step: at a frame time the
    target is exactly that of converting the frame, and velocities stay
    continuous across frames. Any other source (live VMC) is sampled at every step, and a pose
    it returns again (the same object: the input has not changed) is not
    converted again. `per_step=True` samples a framed source at every step
    too (the reference the framed path is tested against).
    """

    def __init__(
        self,
        source: MotionSource,
        avatar: AvatarModel,
        timestep: float,
        t0: float = 0.0,
        *,
        per_step: bool = False,
    ):
        self.source = source
        self.avatar = avatar
        self.timestep = timestep
        self.t0 = t0
        self.floor = FloorFit(avatar)
        self.framed: FramedSource | None = (
            source if isinstance(source, FramedSource) and not per_step else None
        )
        if self.framed is not None:
            p = self.framed.frame_period
            if not (math.isfinite(p) and p > 0):
                raise ValueError(f"frame period = {p!r} must be positive [s]")
        self._frames: dict[int, Array] = {}  # input frame -> unclamped q (nv,)
        self._last: tuple[Pose, Array] | None = None  # the last pose converted, its q
        self._segment: tuple[int, Array] | None = None  # frame k, then q of k-1..k+2 (4, nv)
        self._last_fit: Array | None = None  # the last live pose's q on the floor
        # t, then q(t) clamped, q(t+h) unclamped and clamped
        self._window: tuple[float, Array, Array, Array] | None = None

    def _on_floor(self, q: Array) -> Array:
        """q (nv,) with its root shifted to rest the colliders on the floor (in place)."""
        q[2] += self.floor.shift(self.avatar.clamp(q))
        return q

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
            return self._on_floor(self._spline(t))
        pose = self.source.pose_at(self.t0 + t)
        last = self._last
        if last is not None and last[0] is pose and self._last_fit is not None:
            return self._last_fit  # the same live pose: the same targets, floor included
        self._last_fit = self._on_floor(self._convert(pose, near).copy())
        return self._last_fit

    def _frame(self, k: int) -> Array:
        """Input frame k converted (cached), continuing from a neighbour already converted."""
        q = self._frames.get(k)
        if q is None:
            assert self.framed is not None
            near = self._frames.get(k - 1)
            if near is None:
                near = self._frames.get(k + 1)
            q = self._convert(self.framed.frame_pose(k), near)
            if len(self._frames) >= _FRAMES_KEPT:
                far = max(self._frames, key=lambda j: abs(j - k))
                del self._frames[far]
            self._frames[k] = q
        return q

    def _spline(self, t: float) -> Array:
        """Unclamped q (nv,) at stream time t [s] from the four input frames around it (a new
        array; the floor fit comes after, at every step: a planted sole stays on the floor
        between frames, where a spline through fitted frames dipped it 0.8 mm in, enough
        for the x1000 tracking simulation's contact to part it from the main one)."""
        assert self.framed is not None
        x = (self.t0 + t) / self.framed.frame_period
        k = math.floor(x)
        if x - k > 1.0 - _ON_FRAME:
            k += 1
        u = x - k
        if u < _ON_FRAME:
            return self._frame(k).copy()
        seg = self._segment
        if seg is None or seg[0] != k:
            qk = self._frame(k)  # converted first: its neighbours continue from it
            q1, q2, q0 = self._frame(k + 1), self._frame(k + 2), self._frame(k - 1)
            seg = self._segment = (k, np.stack([q0, qk, q1, q2]))  # (4, nv)
        out: Array = catmull_rom_weights(u) @ seg[1]
        return out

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
