"""Clips: a looping clip loops in place."""

from __future__ import annotations

import numpy as np

from pliant.client.motion.library import builtin_clip
from pliant.shared.avatar import AvatarModel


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
