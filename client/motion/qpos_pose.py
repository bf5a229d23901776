"""Poses <-> joint coordinates: `pose_to_qpos` and its inverse `qpos_to_pose`.

Every bone's local rotation is the intrinsic composition of its hinges in
the order of joints.py, R = R(a1, q1) R(a2, q2) ...; the root's rotation is
that of its hinges z, y, x, and its position is the hips' rest position
plus the three slides. `pose_to_qpos(avatar, qpos_to_pose(avatar, q))`
gives q back for q inside the joint ranges as long as every bone's middle
Euler angle stays away from +/-90 deg (root included).
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from pliant.client.motion.pose import Pose
from pliant.shared.avatar import AvatarModel
from pliant.shared.errors import MotionError
from pliant.shared.rotations import quat_from_euler

Array = npt.NDArray[np.float64]


def pose_to_qpos(avatar: AvatarModel, pose: Pose, near: Array | None = None) -> Array:
    """Joint targets (nv,) for a pose, within the avatar's joint ranges.

    near: the previous targets (nv,), when following a motion: each bone's
    Euler angles then stay on the branch closest to them and every hinge
    continues from them without a 2 pi jump (see `pose_angles`).
    """
    return avatar.clamp(pose_angles(avatar, pose, near))


def pose_angles(avatar: AvatarModel, pose: Pose, near: Array | None = None) -> Array:
    """Joint coordinates (nv,) of a pose before the joint ranges apply [m | rad].

    Without `near`, each limited hinge takes the 2 pi representative of its
    angle nearest to its range (so an angle just past -180 deg outside a
    range ending at -110 deg means -110, not the other limit), and each
    three-hinge bone the Euler branch that violates its ranges least.
    With `near` (the previous unclamped coordinates of a motion), each
    bone stays on the branch nearest them and every hinge unwraps from them:
    the result is continuous in time, and so is its clamp to the ranges,
    which only ever stops a hinge at the limit it crossed.
    """
    bones = avatar.description.skeleton.names
    quats = np.array([pose.rotation(b) for b in bones])
    q = np.empty(avatar.nv)
    q[:3] = pose.root_position - np.asarray(avatar.description.skeleton.bone("hips").offset)
    angles = avatar.euler(quats)
    lo, hi = avatar.limits
    if near is not None:
        angles = avatar.euler.closest(angles, near[3:], np.ones(angles.size, dtype=bool))
    else:
        angles = avatar.euler.least_violation(angles, lo[3:], hi[3:])
    q[3:] = angles
    return q


def bone_hinges(avatar: AvatarModel) -> list[tuple[str, str, list[int]]]:
    """Per bone in model order: (bone name, hinge axes such as "zyx", qpos indices of the hinges).

    The root ("hips") lists its three hinges; its slides are q[0:3].
    """
    out: list[tuple[str, str, list[int]]] = []
    for i, d in enumerate(avatar.dofs):
        if d.kind != "hinge":
            continue
        if not out or out[-1][0] != d.bone:
            out.append((d.bone, "", []))
        bone, axes, idx = out[-1]
        out[-1] = (bone, axes + d.axis, [*idx, i])
    return out


def qpos_to_pose(avatar: AvatarModel, q: Array) -> Pose:
    """The Pose (root position [m], local bone quaternions w,x,y,z) of joint coordinates q (nv,).

    Raises:
        MotionError: q has the wrong shape or a non-finite entry.
    """
    q = np.asarray(q, dtype=np.float64)
    if q.shape != (avatar.nv,):
        raise MotionError(f"qpos must have shape ({avatar.nv},), got {q.shape}")
    if not np.all(np.isfinite(q)):
        raise MotionError(f"qpos entry {int(np.argmax(~np.isfinite(q)))} is not finite")
    root = avatar.root_rest_position() + q[:3]
    rotations = {bone: quat_from_euler(axes, q[idx]) for bone, axes, idx in bone_hinges(avatar)}
    return Pose.unchecked(root, rotations)  # the avatar's own bones, unit quaternions
