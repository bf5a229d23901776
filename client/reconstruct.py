"""Joint angles back from a snapshot's body poses (what a viewer or a benchmark sees)."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from pliant.client.motion.pose import Pose
from pliant.client.motion.qpos_pose import pose_to_qpos
from pliant.shared.avatar import AvatarModel
from pliant.shared.room.model import Placement
from pliant.shared.rotations import quat_conj, quat_from_axis_angle, quat_mul, quat_rotate
from pliant.shared.skeleton import BONE_PARENTS

Array = npt.NDArray[np.float64]


def qpos_from_bodies(
    avatar: AvatarModel,
    positions: Array,
    quaternions: Array,
    placement: Placement,
    near: Array | None = None,
) -> Array:
    """The avatar's qpos (nv,) in its own play space from world body poses (nb, 3), (nb, 4).

    Bone frames are world-aligned at rest, so each body's local rotation is
    its parent's world rotation inverted times its own; the play space's yaw
    and origin are taken off the root.
    """
    yaw = quat_from_axis_angle((0.0, 0.0, 1.0), placement.yaw)
    inv = quat_conj(yaw)
    world = {}
    for i, name in enumerate(avatar.bodies):
        q = quaternions[i] / np.linalg.norm(quaternions[i])
        world[name] = quat_mul(inv, q)
    rots = {}
    for name, q in world.items():
        parent = BONE_PARENTS[name]
        rots[name] = q if parent is None else quat_mul(quat_conj(world[parent]), q)
    root = quat_rotate(inv, positions[0] - np.array([placement.x, placement.y, 0.0]))
    return pose_to_qpos(avatar, Pose(root, rots), near)
