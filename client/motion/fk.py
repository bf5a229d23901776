"""Forward kinematics: where a pose (or a whole clip) puts each joint of a skeleton.

A bone's joint sits at its parent's joint plus the parent's world rotation
applied to the bone's rest offset; the hips joint sits at the root position.
Rotations of bones the skeleton lacks are ignored; bones a pose does not
drive count as identity (see `pliant.client.motion.pose`).
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
import numpy.typing as npt

from pliant.client.motion.pose import Clip, Pose
from pliant.client.motion.quat_batch import qmul, qrot
from pliant.shared.skeleton import Skeleton

Array = npt.NDArray[np.float64]


def _fk(
    root: Array, local: Mapping[str, Array], skeleton: Skeleton, tips: bool
) -> tuple[dict[str, Array], dict[str, Array]]:
    """root (..., 3) [m], local bone -> (..., 4). Returns joint and tip positions (..., 3)."""
    ident = np.zeros((*root.shape[:-1], 4))
    ident[..., 0] = 1.0
    world: dict[str, Array] = {}
    pos: dict[str, Array] = {}
    tip: dict[str, Array] = {}
    for b in skeleton.bones:
        q = local.get(b.name, ident)
        if b.parent is None:
            world[b.name] = q
            pos[b.name] = root
        else:
            world[b.name] = qmul(world[b.parent], q)
            pos[b.name] = pos[b.parent] + qrot(world[b.parent], np.asarray(b.offset))
        if tips:
            tip[b.name] = pos[b.name] + qrot(world[b.name], np.asarray(b.tail))
    return pos, tip


def batch_positions(
    root: Array, local: Mapping[str, Array], skeleton: Skeleton
) -> tuple[dict[str, Array], dict[str, Array]]:
    """Joint and tail-end positions (..., 3) [m] for root (..., 3) and local rotations (..., 4).

    local maps bone name -> rotation stack; bones missing from it are identity.
    """
    return _fk(np.asarray(root, dtype=np.float64), local, skeleton, tips=True)


def world_joint_positions(pose: Pose, skeleton: Skeleton) -> dict[str, Array]:
    """World position (3,) [m] of every joint of skeleton in this pose, by bone name."""
    local = {b: np.asarray(q, dtype=np.float64) for b, q in pose.rotations.items()}
    pos, _ = _fk(np.asarray(pose.root_position, dtype=np.float64), local, skeleton, tips=False)
    return pos


def world_tip_positions(pose: Pose, skeleton: Skeleton) -> dict[str, Array]:
    """World position (3,) [m] of every bone's tail end (joint + rotated tail), by bone name."""
    local = {b: np.asarray(q, dtype=np.float64) for b, q in pose.rotations.items()}
    _, tip = _fk(np.asarray(pose.root_position, dtype=np.float64), local, skeleton, tips=True)
    return tip


def clip_joint_positions(clip: Clip, skeleton: Skeleton) -> dict[str, Array]:
    """World positions (F, 3) [m] of every joint over all F frames of clip, by bone name."""
    local = {b: clip.rotations[:, k] for k, b in enumerate(clip.bones)}
    pos, _ = _fk(clip.root_positions, local, skeleton, tips=False)
    return pos


def clip_tip_positions(clip: Clip, skeleton: Skeleton) -> dict[str, Array]:
    """World positions (F, 3) [m] of every bone's tail end over all F frames, by bone name."""
    local = {b: clip.rotations[:, k] for k, b in enumerate(clip.bones)}
    _, tip = _fk(clip.root_positions, local, skeleton, tips=True)
    return tip
