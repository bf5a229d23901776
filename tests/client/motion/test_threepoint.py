"""Three-point IK: reachable targets made by forward kinematics, standing legs, hips under the head,
unreachable and malformed input, and the qpos <-> Pose round trip."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import numpy.typing as npt
import pytest

from pliant.client.motion.qpos_pose import bone_hinges, pose_to_qpos, qpos_to_pose
from pliant.client.motion.sampling import TargetStream
from pliant.client.motion.threepoint import (
    ThreePointIK,
    ThreePointMotion,
    ThreePointSample,
    scripted_three_point,
    sites_sample,
)
from pliant.shared.avatar import AvatarModel, build_avatar
from pliant.shared.errors import MotionError

Array = npt.NDArray[np.float64]


@pytest.fixture(scope="module")
def avatar() -> AvatarModel:
    return build_avatar()


@pytest.fixture
def ik(avatar: AvatarModel) -> ThreePointIK:
    return ThreePointIK(avatar)


def random_pose(ik: ThreePointIK, rng: np.random.Generator) -> Array:
    """Hinges uniform in their ranges, legs standing, hips upright with a random yaw and shift.

    Poses that bend the eyes lower than `crouch_slack` are drawn again: the IK would read
    those as a crouch and lower the hips, so they are not reachable with standing hips.
    """
    avatar = ik.avatar
    data = mujoco.MjData(ik.model)
    eye_z = sites_sample(ik.model, data, avatar.rest_qpos()).head_pos[2]
    while True:
        q = avatar.rest_qpos()
        for i, d in enumerate(avatar.dofs):
            if d.range is not None and not ik.legs[i]:
                q[i] = rng.uniform(*d.range)
        q[:2] = rng.uniform(-0.3, 0.3, 2)
        q[3] = rng.uniform(-0.6, 0.6)
        if sites_sample(ik.model, data, q).head_pos[2] > eye_z - ik.crouch_slack:
            return q


def follow(ik: ThreePointIK, q_from: Array, q_to: Array, steps: int, hold: int) -> ThreePointSample:
    """Feed the sites along the joint-space path q_from -> q_to (a performer moving), then hold."""
    data = mujoco.MjData(ik.model)
    sample = sites_sample(ik.model, data, q_from)
    for k in range(steps + hold):
        u = min(1.0, (k + 1) / steps)
        sample = sites_sample(ik.model, data, (1.0 - u) * q_from + u * q_to)
        ik.solve(sample)
    return sample


def test_reproduces_reachable_site_poses(avatar: AvatarModel, ik: ThreePointIK) -> None:
    rng = np.random.default_rng(7)
    lo, hi = avatar.limits
    for _ in range(12):
        target = random_pose(ik, rng)
        ik.reset()
        sample = follow(ik, ik.standing, target, steps=20, hold=5)
        assert np.all(ik.pose_error(sample) < 0.02)
        assert np.all(np.degrees(ik.orientation_error(sample)) < 3.0)
        q = ik.q
        assert np.all(q[ik.legs] == 0.0)  # legs at the standing pose
        assert np.all((q >= lo - 1e-9) & (q <= hi + 1e-9))


def glide(ik: ThreePointIK, offset: Array, solves: int = 40, ramp: int = 30) -> ThreePointSample:
    """Solve `solves` times while the standing pose's three sites move by `offset`, reached
    over the first `ramp` solves. -> the last sample."""
    base = sites_sample(ik.model, mujoco.MjData(ik.model), ik.standing)
    for k in range(solves):
        d = offset * min(1.0, (k + 1) / ramp)
        sample = ThreePointSample(
            base.head_pos + d,
            base.head_quat,
            base.left_pos + d,
            base.left_quat,
            base.right_pos + d,
            base.right_quat,
        )
        ik.solve(sample)
    return sample


def test_hips_follow_the_head_horizontally(avatar: AvatarModel, ik: ThreePointIK) -> None:
    shift = np.array([0.3, -0.2, 0.0])
    sample = glide(ik, shift)
    assert np.allclose(ik.q[:3], shift, atol=0.01)
    assert np.all(ik.pose_error(sample) < 0.01)
    assert np.all(ik.q[ik.legs] == 0.0)


def test_crouching_lowers_the_hips_with_straight_legs(ik: ThreePointIK) -> None:
    sample = glide(ik, np.array([0.0, 0.0, -0.4]))
    drop = -ik.q[2]
    assert 0.4 - ik.crouch_slack - 0.05 < drop < 0.4 + 0.01
    assert np.all(ik.pose_error(sample) < 0.02)
    assert np.all(ik.q[ik.legs] == 0.0)


def test_unreachable_hand_points_at_the_target(avatar: AvatarModel, ik: ThreePointIK) -> None:
    data = mujoco.MjData(ik.model)
    base = sites_sample(ik.model, data, ik.standing)
    far = np.array([1.5, -2.5, 1.8])  # 3 m from the right shoulder
    sample = ThreePointSample(
        base.head_pos, base.head_quat, base.left_pos, base.left_quat, far, base.right_quat
    )
    for _ in range(60):
        q = ik.solve(sample)
    lo, hi = avatar.limits
    assert np.all(np.isfinite(q)) and np.all((q >= lo - 1e-9) & (q <= hi + 1e-9))
    assert np.all(q[ik.legs] == 0.0)
    shoulder = ik.data.xpos[ik.model.body("rightUpperArm").id]
    palm = ik.data.site_xpos[ik.model.site("right_palm").id]
    a, b = palm - shoulder, far - shoulder
    angle = math.degrees(math.acos(np.dot(a, b) / np.linalg.norm(a) / np.linalg.norm(b)))
    assert angle < 10.0
    assert ik.pose_error(sample)[0] < 0.1  # the head stays close to its own target


def test_non_finite_or_non_unit_sample_is_rejected() -> None:
    z, q = np.zeros(3), np.array([1.0, 0.0, 0.0, 0.0])
    with pytest.raises(MotionError, match="left controller quaternion is not finite"):
        ThreePointSample(z, q, z, np.array([np.nan, 0.0, 0.0, 0.0]), z, q)
    with pytest.raises(MotionError, match="headset position is not finite"):
        ThreePointSample(np.array([0.0, np.inf, 0.0]), q, z, q, z, q)
    with pytest.raises(MotionError, match="right controller quaternion is not unit"):
        ThreePointSample(z, q, z, q, z, 2.0 * q)
    with pytest.raises(MotionError, match=r"shape \(3,\)"):
        ThreePointSample(np.zeros(2), q, z, q, z, q)


def test_qpos_pose_round_trip(avatar: AvatarModel) -> None:
    rng = np.random.default_rng(3)
    lo, hi = avatar.limits
    middle = [idx[1] for _, _, idx in bone_hinges(avatar) if len(idx) > 1]
    lim80 = math.radians(80.0)
    for _ in range(50):
        q = rng.uniform(np.maximum(lo, -math.pi + 1e-3), np.minimum(hi, math.pi - 1e-3))
        q[:3] = rng.uniform(-1.0, 1.0, 3)
        q[middle] = np.clip(q[middle], -lim80, lim80)
        back = pose_to_qpos(avatar, qpos_to_pose(avatar, q))
        np.testing.assert_allclose(back, q, atol=1e-9)
    with pytest.raises(MotionError, match="not finite"):
        qpos_to_pose(avatar, np.full(avatar.nv, np.nan))


@pytest.mark.parametrize("kind", ["wave", "reach", "nod"])
def test_scripted_tracks_are_tracked(avatar: AvatarModel, kind: str) -> None:
    track = scripted_three_point(kind, avatar)
    motion = ThreePointMotion(track, avatar)
    errors = []
    for k in range(90):
        motion.qpos_at(k / 60.0)
        errors.append(motion.ik.pose_error(track(k / 60.0)))
    assert np.max(errors[45:]) < 0.01
    s = track(1.0 + 1.0 / 6.0)
    shoulder_z = avatar.description.skeleton.rest_positions()["rightUpperArm"][2]
    if kind == "wave":
        assert s.right_pos[2] > shoulder_z + 0.2
    if kind == "reach":
        assert abs(s.left_pos[1] - s.right_pos[1]) < 0.05 and s.left_pos[0] > 0.4


def test_unknown_track_is_rejected(avatar: AvatarModel) -> None:
    with pytest.raises(MotionError, match="unknown three-point track"):
        scripted_three_point("juggle", avatar)


def test_motion_feeds_target_stream(avatar: AvatarModel) -> None:
    """The stream converts each device tick once: at a tick its targets are the IK's
    (every 25th 2 ms step is a 60 Hz tick), in between a spline through the ticks, near
    the motion's own linear blend and without its velocity steps."""
    motion = ThreePointMotion(scripted_three_point("wave", avatar), avatar)
    stream = TargetStream(motion, avatar, timestep=0.002)
    qs, vs = [], []
    for k in range(200):
        q, v = stream.at_step(k)
        assert np.all(np.isfinite(q)) and np.all(np.isfinite(v))
        want = motion.qpos_at(k * 0.002)
        want = stream.on_floor(want)  # the stream rests the soles on the floor
        np.testing.assert_allclose(q, want, atol=1e-9 if k % 25 == 0 else 5e-3)
        qs.append(q)
        vs.append(v)
    accel = np.abs(np.diff(np.array(vs), axis=0)).max() / 0.002
    linear = np.array([motion.qpos_at(k * 0.002) for k in range(200)])
    linear_v = (linear[2:] - linear[:-2]) / (2 * 0.002)
    assert accel < np.abs(np.diff(linear_v, axis=0)).max() / 0.002  # [rad/s^2]


def test_nan_from_the_track_raises(avatar: AvatarModel) -> None:
    def broken(t: float) -> ThreePointSample:
        z, q = np.zeros(3), np.array([1.0, 0.0, 0.0, 0.0])
        return ThreePointSample(z, q, z, np.full(4, np.nan), z, q)

    with pytest.raises(MotionError, match="left controller"):
        ThreePointMotion(broken, avatar).qpos_at(0.0)
