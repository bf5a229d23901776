"""The target stream converts each input frame once: the targets at frame times are those
of converting every step, in between a spline through them, and a live pose that did not
change is not converted again."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from pliant.client.motion import sampling
from pliant.client.motion.library import builtin_clip
from pliant.client.motion.pose import Clip, FramedSource, Pose
from pliant.client.motion.qpos_pose import pose_angles
from pliant.client.motion.sampling import TargetStream
from pliant.client.sources import TimeScaledFrames, make_source
from pliant.shared.avatar import TIMESTEP, AvatarModel

STEPS_PER_FRAME = 10  # a clip re-timed to 20 ms frames: every 10th step is a frame


class Counting:
    """A framed source that counts its reads."""

    def __init__(self, source: Any) -> None:
        self.source = source
        self.frames: list[int] = []
        self.samples = 0

    def pose_at(self, t: float) -> Pose:
        self.samples += 1
        pose: Pose = self.source.pose_at(t)
        return pose

    def frame_pose(self, k: int) -> Pose:
        self.frames.append(k)
        pose: Pose = self.source.frame_pose(k)
        return pose

    @property
    def frame_period(self) -> float:
        return float(self.source.frame_period)

    @property
    def duration(self) -> float:
        return float(self.source.duration)


def _retimed(avatar: AvatarModel, name: str, loop: bool) -> Clip:
    c = builtin_clip(name, avatar.description.skeleton, loop=loop)
    return Clip(c.bones, c.root_positions, c.rotations, STEPS_PER_FRAME * TIMESTEP, loop)


def _targets(stream: TargetStream, n: int) -> tuple[np.ndarray, np.ndarray]:
    out = [stream.at_step(k) for k in range(n)]
    return np.array([q for q, _ in out]), np.array([v for _, v in out])


@pytest.mark.parametrize("name", ["dance", "punch"])
def test_framed_targets_equal_the_per_step_targets_at_frame_times(
    avatar: AvatarModel, name: str
) -> None:
    clip = _retimed(avatar, name, loop=False)
    n = min(clip.n_frames - 3, 60) * STEPS_PER_FRAME
    # feet not planted: a framed stream plants them from the frames around (ahead too),
    # a per-step one causally (see the planting tests)
    framed, _ = _targets(TargetStream(clip, avatar, TIMESTEP, plant=False), n)
    every, _ = _targets(TargetStream(clip, avatar, TIMESTEP, per_step=True, plant=False), n)
    at_frames = slice(0, n, STEPS_PER_FRAME)
    np.testing.assert_allclose(framed[at_frames], every[at_frames], rtol=0, atol=1e-9)
    # in between: a spline through the same converted frames, not another motion
    assert np.abs(framed - every).max() < 0.03  # [rad | m]
    assert np.percentile(np.abs(framed - every), 99) < 5e-3


def test_a_framed_source_is_converted_once_per_frame(avatar: AvatarModel) -> None:
    clip = builtin_clip("walk", avatar.description.skeleton, loop=True)
    src = Counting(clip)
    assert isinstance(src, FramedSource)
    stream = TargetStream(src, avatar, TIMESTEP)
    n = 1000  # 2 s
    _targets(stream, n)
    assert src.samples == 0
    assert len(src.frames) == len(set(src.frames))  # each frame read once
    # and 2 before, 3 after, plus on each side the frames whose stance (from the speeds of
    # the frames next to them) reaches the planted feet's drops
    assert len(src.frames) <= n * TIMESTEP / clip.frame_time + 5 + 2 * (
        stream._reach + stream._gap + 2
    )


def test_a_looping_clip_crosses_its_seam_without_a_jump(avatar: AvatarModel) -> None:
    clip = builtin_clip("dance", avatar.description.skeleton, loop=True)
    n = round(2.5 * clip.duration / TIMESTEP)  # two seams
    framed, v = _targets(TargetStream(clip, avatar, TIMESTEP), n)
    every, _ = _targets(TargetStream(clip, avatar, TIMESTEP, per_step=True), n)
    jump = np.abs(np.diff(framed, axis=0)).max()
    assert jump <= np.abs(np.diff(every, axis=0)).max()
    assert jump < 0.1  # [rad] in one 2 ms step (the per-step path: 0.25 at the seam)
    # velocities are the central differences of these targets
    np.testing.assert_allclose(v[1:-1], (framed[2:] - framed[:-2]) / (2 * TIMESTEP), atol=1e-6)


def test_a_live_pose_that_did_not_change_is_converted_once(
    avatar: AvatarModel, monkeypatch: pytest.MonkeyPatch
) -> None:
    clip = builtin_clip("walk", avatar.description.skeleton, loop=True)
    poses = [clip.frame_pose(k) for k in range(3)]

    class Live:  # a new pose object every 8 steps, like 60 Hz VMC frames at 500 Hz
        def __init__(self) -> None:
            self.reads = 0

        def pose_at(self, t: float) -> Pose:
            self.reads += 1
            return poses[min(max(int(t / (8 * TIMESTEP)), 0), 2)]

        @property
        def duration(self) -> float:
            return float("inf")

    calls = []

    def counted(*args: Any) -> np.ndarray:
        calls.append(args)
        return pose_angles(*args)

    monkeypatch.setattr(sampling, "pose_angles", counted)
    live = Live()
    stream = TargetStream(live, avatar, TIMESTEP)
    assert stream.framed is None
    for k in range(30):
        q, _ = stream.at_step(k)
    assert live.reads >= 30 and len(calls) == 3
    framed = TargetStream(clip, avatar, TIMESTEP)
    third = framed.at(2 * clip.frame_time)[0]
    assert framed.planter is not None
    legs = np.concatenate(framed.planter.legs)
    rest = np.setdiff1d(np.arange(avatar.nv), legs)
    np.testing.assert_allclose(q[rest], third[rest], rtol=0, atol=1e-12)  # the pose's own
    # the planted legs: the framed path averages what planting changes over the frames
    # around (`plant.smoothing_weights`), the live one plants each pose as it comes
    np.testing.assert_allclose(q[legs], third[legs], rtol=0, atol=0.01)


def test_a_faster_framed_source_has_the_same_frames_closer_together(avatar: AvatarModel) -> None:
    walk = make_source("clip:walk", avatar)
    fast = make_source("clip:walk", avatar, speed=2.0)
    assert isinstance(fast, TimeScaledFrames) and isinstance(walk, Clip)
    assert fast.frame_period == walk.frame_time / 2
    a = TargetStream(walk, avatar, TIMESTEP).at(10 * walk.frame_time)[0]
    b = TargetStream(fast, avatar, TIMESTEP).at(10 * fast.frame_period)[0]
    np.testing.assert_allclose(a, b, atol=1e-9)
