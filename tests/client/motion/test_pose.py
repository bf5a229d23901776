"""Clips: a looping clip loops in place; its frames are its poses, unit, checked once."""

from __future__ import annotations

import numpy as np
import pytest

from pliant.client.motion.library import builtin_clip
from pliant.client.motion.pose import Clip
from pliant.shared.avatar import AvatarModel
from pliant.shared.errors import MotionError


def test_a_looping_clip_comes_back_to_where_it_started(avatar: AvatarModel) -> None:
    walk = builtin_clip("walk", avatar.description.skeleton, loop=True)
    start = walk.pose_at(0.0).root_position
    h = 0.002
    roots = np.array(
        [walk.pose_at(k * h).root_position for k in range(round(5 * walk.duration / h))]
    )
    # every cycle ends where the first began; never further than one cycle's stride
    for c in range(1, 5):
        np.testing.assert_allclose(walk.pose_at(c * walk.duration).root_position, start, atol=1e-9)
    stride = np.linalg.norm(walk.root_positions[-1, :2] - walk.root_positions[0, :2])
    assert stride > 0.3  # the clip does walk
    assert np.linalg.norm(roots[:, :2] - start[:2], axis=1).max() < stride
    # and without a jump at the loop
    assert np.linalg.norm(np.diff(roots, axis=0), axis=1).max() < 5.0 * h  # [m/step] < 5 m/s


def _quarter_second_clip(walk: Clip, loop: bool) -> Clip:
    """The clip at 4 frames/s, so that frame times are exact in binary."""
    return Clip(walk.bones, walk.root_positions, walk.rotations, 0.25, loop, walk.source)


def test_a_clip_frame_is_its_pose_at_that_time_wrapped_or_held(avatar: AvatarModel) -> None:
    walk = builtin_clip("walk", avatar.description.skeleton, loop=True)
    for loop in (True, False):
        clip = _quarter_second_clip(walk, loop)
        n = clip.n_frames
        for k in [-3, -1, 0, 1, n // 2, n - 2, n - 1, n, 2 * n + 3]:
            a, b = clip.frame_pose(k), clip.pose_at(k * 0.25)
            np.testing.assert_allclose(a.root_position, b.root_position, atol=1e-12)
            for bone in clip.bones:
                q = a.rotation(bone)
                assert abs(np.linalg.norm(q) - 1.0) < 1e-12
                assert abs(float(np.dot(q, b.rotation(bone)))) > 1.0 - 1e-12, (loop, k, bone)


def test_clip_poses_are_unit_even_from_a_slightly_unnormalised_file(avatar: AvatarModel) -> None:
    walk = builtin_clip("walk", avatar.description.skeleton, loop=False)
    clip = Clip(walk.bones, walk.root_positions, walk.rotations * 1.01, walk.frame_time)
    for pose in (clip.pose_at(0.0), clip.pose_at(0.51), clip.frame_pose(3)):
        norms = [np.linalg.norm(q) for q in pose.rotations.values()]
        np.testing.assert_allclose(norms, 1.0, atol=1e-12)


def test_a_zero_quaternion_in_a_clip_is_refused_naming_frame_and_bone(
    avatar: AvatarModel,
) -> None:
    walk = builtin_clip("walk", avatar.description.skeleton, loop=False)
    rotations = walk.rotations.copy()
    j = walk.bones.index("leftLowerArm")
    rotations[7, j] = 0.0
    with pytest.raises(MotionError, match="frame 7: rotation of 'leftLowerArm' is a zero"):
        Clip(walk.bones, walk.root_positions, rotations, walk.frame_time)
