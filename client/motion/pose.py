"""Poses and clips: what every motion input produces.

A pose is the root (hips) position in the world and one local rotation per
bone, relative to the parent bone's frame, in the conventions of
`pliant.shared.skeleton` (+X forward, +Y left, +Z up, bone frames
world-aligned at the T pose, so the rest pose has every rotation identity).
The hips rotation is the root's world orientation. Bones that a source does
not drive are absent and mean identity.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np
import numpy.typing as npt

from pliant.shared.errors import MotionError
from pliant.shared.rotations import IDENTITY, quat_mul
from pliant.shared.skeleton import BONE_NAMES, BONE_PARENTS

Array = npt.NDArray[np.float64]


@dataclass(frozen=True)
class Pose:
    """root_position: (3,) [m]; rotations: bone name -> (4,) unit quaternion (w, x, y, z)."""

    root_position: Array
    rotations: Mapping[str, Array] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if np.shape(self.root_position) != (3,) or not np.all(np.isfinite(self.root_position)):
            raise MotionError(f"root position must be 3 finite numbers, got {self.root_position!r}")
        if not self.rotations:
            return
        try:
            quats = np.array(list(self.rotations.values()), dtype=np.float64)
        except (ValueError, TypeError):
            quats = np.zeros((0, 4))
        ok = quats.shape == (len(self.rotations), 4) and bool(np.all(np.isfinite(quats)))
        norms = np.linalg.norm(quats, axis=1) if ok else np.zeros(0)
        if (
            ok
            and bool(np.all(np.abs(norms - 1.0) <= 1e-3))
            and BONE_PARENTS.keys() >= self.rotations.keys()
        ):
            return
        for bone, q in self.rotations.items():  # find the culprit for the message
            if bone not in BONE_PARENTS:
                raise MotionError(f"unknown joint {bone!r}: not a VRM humanoid bone name")
            if np.shape(q) != (4,) or not np.all(np.isfinite(q)):
                raise MotionError(f"rotation of {bone!r} must be 4 finite numbers, got {q!r}")
            n = float(np.linalg.norm(q))
            if abs(n - 1.0) > 1e-3:
                raise MotionError(f"rotation of {bone!r} is not a unit quaternion (norm {n:.4f})")

    @classmethod
    def unchecked(cls, root_position: Array, rotations: Mapping[str, Array]) -> Pose:
        """A Pose of values already checked where they entered (a Clip's frames, a VMC
        frame whose every message was checked): a finite (3,) root and unit quaternions of
        known bones, by construction. Skips the per-pose check, which costs more than the
        conversion it guards at the rate poses are made."""
        pose = object.__new__(cls)
        object.__setattr__(pose, "root_position", root_position)
        object.__setattr__(pose, "rotations", rotations)
        return pose

    def rotation(self, bone: str) -> Array:
        return self.rotations.get(bone, IDENTITY)


class MotionSource(Protocol):
    """Anything that gives the performer's pose at a time [s] from its start."""

    def pose_at(self, t: float) -> Pose: ...

    @property
    def duration(self) -> float:
        """Length [s]; a looping or live source may return math.inf."""
        ...


@runtime_checkable
class FramedSource(MotionSource, Protocol):
    """A MotionSource sampled at a fixed rate (a clip, a three-point track): its frames.

    `frame_pose(k)` is the input's own k-th frame on the source's time line, at
    k * frame_period [s] (k may run past either end: a looping source wraps, another
    holds its end frames), so a consumer can convert each frame once and interpolate
    between them instead of converting the source at every step.
    """

    @property
    def frame_period(self) -> float:
        """[s] between frames."""
        ...

    def frame_pose(self, k: int) -> Pose: ...


@dataclass(frozen=True)
class Clip:
    """A recorded motion, frames at a fixed rate.

    Attributes:
        bones: names of the driven bones, B of them.
        root_positions: (F, 3) [m].
        rotations: (F, B, 4) local quaternions (w, x, y, z).
        frame_time: [s] between frames.
        loop: whether pose_at wraps around past the end (else it holds the last frame).
        source: where it came from, for messages.
    """

    bones: tuple[str, ...]
    root_positions: Array
    rotations: Array
    frame_time: float
    loop: bool = False
    source: str = "<clip>"

    def __post_init__(self) -> None:
        f = self.root_positions.shape[0]
        if f < 1:
            raise MotionError("clip has no frames", self.source)
        if self.root_positions.shape != (f, 3):
            raise MotionError(
                f"root positions must be (F, 3), got {self.root_positions.shape}", self.source
            )
        if self.rotations.shape != (f, len(self.bones), 4):
            raise MotionError(
                f"rotations must be ({f}, {len(self.bones)}, 4), got {self.rotations.shape}",
                self.source,
            )
        if not (np.isfinite(self.frame_time) and self.frame_time > 0):
            raise MotionError(f"frame time must be positive, got {self.frame_time}", self.source)
        for b in self.bones:
            if b not in BONE_PARENTS:
                raise MotionError(f"unknown joint {b!r}: not a VRM humanoid bone name", self.source)
        bad = ~np.isfinite(self.root_positions).all(axis=1) | ~np.isfinite(self.rotations).all(
            axis=(1, 2)
        )
        if bad.any():
            raise MotionError(f"frame {int(np.argmax(bad))} has a non-finite value", self.source)
        zero = np.linalg.norm(self.rotations, axis=2) < 1e-6  # (F, B); unit norm is made on use
        if zero.any():
            fi, bi = np.unravel_index(int(np.argmax(zero)), zero.shape)
            raise MotionError(
                f"frame {int(fi)}: rotation of {self.bones[int(bi)]!r} is a zero quaternion",
                self.source,
            )

    @property
    def n_frames(self) -> int:
        return int(self.root_positions.shape[0])

    @property
    def duration(self) -> float:
        return (self.n_frames - 1) * self.frame_time

    @property
    def frame_period(self) -> float:
        return self.frame_time

    def frame_pose(self, k: int) -> Pose:
        """Frame k exactly, as `pose_at(k * frame_time)` gives it (a looping clip wraps,
        in place; another holds its first and last frames)."""
        n = self.n_frames
        phase = 0.0
        if n == 1:
            i = 0
        elif self.loop:
            i = k % (n - 1)
            phase = i / (n - 1)
        else:
            i = min(max(k, 0), n - 1)
        root = self.root_positions[i].copy()
        if phase:
            drift = self.root_positions[-1] - self.root_positions[0]
            root -= phase * np.array([drift[0], drift[1], 0.0])
        quats = self.rotations[i] / np.linalg.norm(self.rotations[i], axis=1, keepdims=True)
        return Pose.unchecked(root, dict(zip(self.bones, quats, strict=True)))

    def pose_at(self, t: float) -> Pose:
        """The pose at time t [s], interpolated between frames.

        Catmull-Rom splines through the frames (quaternions aligned to one
        hemisphere, then renormalised): velocities stay continuous at frame
        boundaries, so a high-gain tracker sees no acceleration spikes there.
        A looping clip loops in place: the horizontal root displacement of
        one cycle (last frame minus first) is taken off linearly over the
        cycle, so the root comes back to where it started at every loop
        without a jump, and an avatar stays in its room however long it
        plays (carried on from cycle to cycle, a bot's punch had drifted
        600 m from its spawn after three hours).
        """
        if self.n_frames == 1:
            u, i = 0.0, 0
        else:
            x = t / self.frame_time
            if self.loop:
                x = x % (self.n_frames - 1)
            x = min(max(x, 0.0), self.n_frames - 1.0)
            i = min(int(x), self.n_frames - 2)
            u = x - i
        phase = 0.0  # [0, 1) through a looping clip's cycle
        if self.loop and self.n_frames > 1:
            phase = (i + u) / (self.n_frames - 1)
        if u == 0.0 or self.n_frames == 1:
            root = self.root_positions[i].copy()
            frame = self.rotations[i] / np.linalg.norm(self.rotations[i], axis=1, keepdims=True)
            rots = dict(zip(self.bones, frame, strict=True))
        else:
            idx = [max(i - 1, 0), i, i + 1, min(i + 2, self.n_frames - 1)]
            w = catmull_rom_weights(u)
            root = w @ self.root_positions[idx]
            quats = self.rotations[idx]  # (4, B, 4)
            signs = np.sign(np.einsum("kbj,bj->kb", quats, quats[1]))
            signs[signs == 0] = 1.0
            blended = np.einsum("k,kb,kbj->bj", w, signs, quats)
            blended /= np.linalg.norm(blended, axis=1, keepdims=True)
            rots = {b: blended[k] for k, b in enumerate(self.bones)}
        if phase:
            drift = self.root_positions[-1] - self.root_positions[0]
            root = root - phase * np.array([drift[0], drift[1], 0.0])
        return Pose.unchecked(root, rots)  # checked as a Clip, unit by construction


def catmull_rom_weights(u: float) -> Array:
    """Weights of the four control points of a uniform Catmull-Rom segment at u in [0, 1]."""
    u2, u3 = u * u, u * u * u
    return 0.5 * np.array([-u3 + 2 * u2 - u, 3 * u3 - 5 * u2 + 2, -3 * u3 + 4 * u2 + u, u3 - u2])


def bspline_weights(u: float) -> Array:
    """Weights of the four control points of a uniform cubic B-spline segment at u in [0, 1].

    Unlike Catmull-Rom it does not pass through its control points (at a point it gives
    (p[k-1] + 4 p[k] + p[k+1]) / 6), but it is twice continuously differentiable: its
    acceleration never jumps at a control point."""
    u2, u3 = u * u, u * u * u
    v = 1.0 - u
    return np.array([v * v * v, 3 * u3 - 6 * u2 + 4, -3 * u3 + 3 * u2 + 3 * u + 1, u3]) / 6.0


def compose_world(pose: Pose) -> dict[str, Array]:
    """World orientation of every bone for this pose (absent bones count as identity)."""
    world: dict[str, Array] = {}
    for b in BONE_NAMES:
        parent = BONE_PARENTS[b]
        local = pose.rotation(b)
        world[b] = local if parent is None else quat_mul(world[parent], local)
    return world
