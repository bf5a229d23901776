"""Retargeting onto the Pliant skeleton: synthetic sources with known answers, and the CMU walk."""

from __future__ import annotations

from pathlib import Path

import mujoco
import numpy as np
import pytest

from pliant.client.motion.bone_map import default_mapping
from pliant.client.motion.bvh import load_bvh, read_bvh
from pliant.client.motion.fk import (
    clip_joint_positions,
    clip_tip_positions,
    world_joint_positions,
    world_tip_positions,
)
from pliant.client.motion.pose import Clip, Pose
from pliant.client.motion.qpos_pose import pose_angles
from pliant.client.motion.quat_batch import qaxis, qmul, qnormalize, qrot
from pliant.client.motion.retarget import SourceMotion, _axes, retarget
from pliant.shared.avatar import AvatarModel
from pliant.shared.errors import MotionError
from pliant.shared.rotations import mat_to_quat, quat_from_axis_angle
from pliant.shared.skeleton import Bone, Skeleton, default_skeleton

MOCAP = Path(__file__).resolve().parents[3].parent / "shared" / "mocap"
CMU = MOCAP / "bvh" / "cmu_131_01.bvh"
needs_cmu = pytest.mark.skipif(not CMU.exists(), reason=f"reference clip {CMU} not present")

SK = default_skeleton()

# --- a synthetic source ---------------------------------------------------------------------------
# Joints in a canonical frame (forward, left, up) [m]: arms hanging down at rest,
# an unmapped joint between the pelvis and each thigh and between chest and neck.
# name, parent, offset, tip, Pliant bone (None: unmapped)
_CANON: list[tuple[str, str | None, tuple[float, float, float], tuple[float, ...], str | None]] = [
    ("pelvis", None, (0.0, 0.0, 0.95), (), "hips"),
    ("l_hipjoint", "pelvis", (0.0, 0.0, 0.0), (), None),
    ("l_thigh", "l_hipjoint", (0.0, 0.1, -0.08), (), "leftUpperLeg"),
    ("l_shin", "l_thigh", (0.0, 0.0, -0.42), (), "leftLowerLeg"),
    ("l_ankle", "l_shin", (0.0, 0.0, -0.40), (), "leftFoot"),
    ("l_toe", "l_ankle", (0.12, 0.0, -0.05), (0.05, 0.0, -0.0), "leftToes"),
    ("r_hipjoint", "pelvis", (0.0, 0.0, 0.0), (), None),
    ("r_thigh", "r_hipjoint", (0.0, -0.1, -0.08), (), "rightUpperLeg"),
    ("r_shin", "r_thigh", (0.0, 0.0, -0.42), (), "rightLowerLeg"),
    ("r_ankle", "r_shin", (0.0, 0.0, -0.40), (), "rightFoot"),
    ("r_toe", "r_ankle", (0.12, 0.0, -0.05), (0.05, 0.0, -0.0), "rightToes"),
    ("back", "pelvis", (0.0, 0.0, 0.0), (), "spine"),
    ("chest", "back", (0.01, 0.0, 0.2), (), "chest"),
    ("chest2", "chest", (0.0, 0.0, 0.2), (), "upperChest"),
    ("lowerneck", "chest2", (0.0, 0.0, 0.0), (), None),
    ("neck", "lowerneck", (0.02, 0.0, 0.15), (), "neck"),
    ("head", "neck", (0.0, 0.0, 0.1), (0.0, 0.0, 0.2), "head"),
    ("l_collar", "chest2", (0.0, 0.0, 0.0), (), "leftShoulder"),
    ("l_upper", "l_collar", (0.0, 0.18, 0.1), (), "leftUpperArm"),
    ("l_fore", "l_upper", (0.0, 0.0, -0.3), (), "leftLowerArm"),
    ("l_hand", "l_fore", (0.0, 0.0, -0.25), (0.0, 0.0, -0.18), "leftHand"),
    ("r_collar", "chest2", (0.0, 0.0, 0.0), (), "rightShoulder"),
    ("r_upper", "r_collar", (0.0, -0.18, 0.1), (), "rightUpperArm"),
    ("r_fore", "r_upper", (0.0, 0.0, -0.3), (), "rightLowerArm"),
    ("r_hand", "r_fore", (0.0, 0.0, -0.25), (0.0, 0.0, -0.18), "rightHand"),
]
NAMES = tuple(c[0] for c in _CANON)
PARENTS = tuple(-1 if c[1] is None else NAMES.index(c[1]) for c in _CANON)
MAPPING = {c[0]: c[4] for c in _CANON if c[4] is not None}
# Y-up source axes like CMU's: canonical (forward, left, up) -> source (left, up, forward)
Y_UP = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])


def _random_rotations(
    rng: np.random.Generator, shape: tuple[int, ...], spread: float
) -> np.ndarray:
    axis = rng.normal(size=(*shape, 3))
    axis /= np.linalg.norm(axis, axis=-1, keepdims=True)
    angle = rng.uniform(-spread, spread, size=shape)
    return qnormalize(
        np.concatenate([np.cos(angle / 2)[..., None], np.sin(angle / 2)[..., None] * axis], -1)
    )


def synthetic(
    frames: int = 6,
    axes: np.ndarray | None = None,
    unit: float = 1.0,
    seed: int = 0,
    canon_root: np.ndarray | None = None,
    canon_rot: np.ndarray | None = None,
) -> SourceMotion:
    """Frame 0 is the rest pose; later frames turn every joint (canonical-frame rotations)."""
    m = np.eye(3) if axes is None else axes
    q = mat_to_quat(m)
    qc = q * np.array([1.0, -1.0, -1.0, -1.0])
    offsets = unit * np.array([c[2] for c in _CANON]) @ m.T
    tips = unit * np.array([c[3] if c[3] else (0.0, 0.0, 0.0) for c in _CANON]) @ m.T
    rng = np.random.default_rng(seed)
    rot = canon_rot if canon_rot is not None else _random_rotations(rng, (frames, len(NAMES)), 1.2)
    rot = rot.copy()
    if canon_rot is None:
        rot[0] = [1.0, 0.0, 0.0, 0.0]
    f = rot.shape[0]
    root = canon_root if canon_root is not None else np.tile([0.0, 0.0, 0.95], (f, 1))
    return SourceMotion(
        names=NAMES,
        parents=PARENTS,
        offsets=offsets,
        tips=tips,
        rotations=qmul(qmul(q, rot), qc),  # the same rotations, expressed in source axes
        root_positions=unit * root @ m.T,
        frame_time=0.01,
        source="synthetic",
    )


def _directions(clip: Clip, sk: Skeleton) -> dict[str, np.ndarray]:
    joints, tips = clip_joint_positions(clip, sk), clip_tip_positions(clip, sk)
    return {b: tips[b] - joints[b] for b in clip.bones}


# Where each mapped bone ends in the source: a joint, or None for the joint's tip.
_ENDS: dict[str, str | None] = {
    "spine": "chest",
    "chest": "chest2",
    "upperChest": "neck",
    "neck": "head",
    "head": None,
}
for _s, _t in (("l", "left"), ("r", "right")):
    _ENDS |= {
        _t + "Shoulder": f"{_s}_upper",
        _t + "UpperArm": f"{_s}_fore",
        _t + "LowerArm": f"{_s}_hand",
        _t + "Hand": None,
        _t + "UpperLeg": f"{_s}_shin",
        _t + "LowerLeg": f"{_s}_ankle",
        _t + "Foot": f"{_s}_toe",
        _t + "Toes": None,
    }


def _source_directions(motion: SourceMotion) -> dict[str, np.ndarray]:
    """Per mapped bone, (F, 3) direction of the source bone [source axes]: the source
    joint's world rotation applied to its rest direction."""
    g = motion.world_rotations()
    rest = motion.rest_positions()
    out = {}
    for joint, bone in MAPPING.items():
        if bone == "hips":
            continue
        k, end = NAMES.index(joint), _ENDS[bone]
        d = motion.tips[k] if end is None else rest[NAMES.index(end)] - rest[k]
        out[bone] = qrot(g[:, k], d)
    return out


def _unit(v: np.ndarray) -> np.ndarray:
    out: np.ndarray = v / np.linalg.norm(v, axis=-1, keepdims=True)
    return out


@pytest.mark.parametrize(("axes", "unit"), [(None, 1.0), (Y_UP, 100.0)])
def test_every_bone_points_where_the_source_bone_points(
    axes: np.ndarray | None, unit: float
) -> None:
    motion = synthetic(axes=axes, unit=unit)
    clip = retarget(motion, SK, MAPPING)
    got = _directions(clip, SK)
    m = np.eye(3) if axes is None else axes
    for b, d in _source_directions(motion).items():
        want = _unit(d @ m)  # back to canonical axes; frame 0 is the rest pose, so no yaw
        np.testing.assert_allclose(_unit(got[b]), want, atol=1e-9, err_msg=b)


def test_rest_frame_maps_target_bones_onto_source_bones() -> None:
    clip = retarget(synthetic(frames=1), SK, MAPPING)
    pose = clip.pose_at(0.0)
    joints, tips = world_joint_positions(pose, SK), world_tip_positions(pose, SK)
    down = np.array([0.0, 0.0, -1.0])
    for side in ("left", "right"):
        for b in ("LowerArm", "Hand"):  # arms hang down at the source rest, not a T pose
            d = _unit(tips[side + b] - joints[side + b])
            np.testing.assert_allclose(d, down, atol=1e-12)
        upper = _unit(tips[side + "UpperArm"] - joints[side + "UpperArm"])
        np.testing.assert_allclose(upper, down, atol=1e-12)
    legs = _unit(tips["leftUpperLeg"] - joints["leftUpperLeg"])
    np.testing.assert_allclose(legs, down, atol=1e-12)


def test_unmapped_joints_are_folded_into_the_next_mapped_bone() -> None:
    rot = np.tile([1.0, 0.0, 0.0, 0.0], (2, len(NAMES), 1))
    rot[1, NAMES.index("l_hipjoint")] = quat_from_axis_angle((0.0, 1.0, 0.0), -np.pi / 2)
    clip = retarget(synthetic(canon_rot=rot), SK, MAPPING)
    joints = clip_joint_positions(clip, SK)
    thigh = _unit(joints["leftLowerLeg"][1] - joints["leftUpperLeg"][1])
    np.testing.assert_allclose(thigh, [1.0, 0.0, 0.0], atol=1e-9)  # the leg lifted forward
    assert "leftUpperLeg" in clip.bones and clip.n_frames == 2


def test_axes_and_unit_do_not_change_the_result() -> None:
    a = retarget(synthetic(), SK, MAPPING)
    b = retarget(synthetic(axes=Y_UP, unit=100.0), SK, MAPPING)
    z_up_facing_left = np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    c = retarget(synthetic(axes=z_up_facing_left, unit=0.5), SK, MAPPING)
    for other in (b, c):
        assert other.bones == a.bones
        np.testing.assert_allclose(other.root_positions, a.root_positions, atol=1e-9)
        dot = np.abs(np.sum(other.rotations * a.rotations, axis=-1))
        np.testing.assert_allclose(dot, 1.0, atol=1e-9)


def test_root_starts_at_origin_facing_x_and_scales_by_leg_length() -> None:
    f = 5
    walk = np.zeros((f, 3))
    walk[:, 1] = np.linspace(0.0, 2.0, f)  # 2 m to the source's left ...
    walk[:, 0] = 3.0
    walk[:, 2] = 0.95
    turn = np.tile([1.0, 0.0, 0.0, 0.0], (f, len(NAMES), 1))
    turn[:, 0] = quat_from_axis_angle((0.0, 0.0, 1.0), np.pi / 2)  # ... which it faces
    clip = retarget(synthetic(canon_root=walk, canon_rot=turn, axes=Y_UP, unit=10.0), SK, MAPPING)
    src_leg = 0.42 + 0.40
    rest = SK.rest_positions()
    tgt_leg = float(
        np.linalg.norm(rest["leftLowerLeg"] - rest["leftUpperLeg"])
        + np.linalg.norm(rest["leftFoot"] - rest["leftLowerLeg"])
    )
    np.testing.assert_allclose(clip.root_positions[0, :2], [0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(
        clip.root_positions[-1, :2], [2.0 * tgt_leg / src_leg, 0.0], atol=1e-9
    )
    np.testing.assert_allclose(clip.rotations[:, 0], np.tile([1.0, 0, 0, 0], (f, 1)), atol=1e-9)


def test_feet_on_the_source_floor_stand_on_the_target_floor() -> None:
    clip = retarget(synthetic(frames=1), SK, MAPPING)  # source toes on its floor at height 0
    joints, tips = clip_joint_positions(clip, SK), clip_tip_positions(clip, SK)
    lowest = min(float(tips["leftToes"][0, 2]), float(joints["leftToes"][0, 2]))
    rest = SK.rest_positions()["leftToes"][2]
    assert lowest == pytest.approx(rest, abs=1e-9)


def test_missing_target_bones_are_skipped_and_folded() -> None:
    bones = tuple(b for b in SK.bones if b.name not in ("upperChest", "leftToes", "rightToes"))
    fixed = []
    for b in bones:
        if b.parent == "upperChest":
            off = tuple(x + y for x, y in zip(b.offset, SK.bone("upperChest").offset, strict=True))
            fixed.append(Bone(b.name, "chest", off, b.tail))  # type: ignore[arg-type]
        elif b.name == "chest":
            fixed.append(Bone(b.name, b.parent, b.offset, (0.0, 0.0, 0.28)))
        else:
            fixed.append(b)
    small = Skeleton(tuple(fixed), SK.height, "no-upper-chest")
    clip = retarget(synthetic(), small, MAPPING)
    assert "upperChest" not in clip.bones and "leftToes" not in clip.bones
    got = _directions(clip, small)
    want = _source_directions(synthetic())
    np.testing.assert_allclose(_unit(got["neck"]), _unit(want["neck"]), atol=1e-9)


@pytest.mark.parametrize(
    ("mapping", "match"),
    [
        ({**MAPPING, "nope": "chest"}, "unknown source joint 'nope'"),
        ({**MAPPING, "lowerneck": "tail"}, "'tail', not a VRM bone"),
        ({**MAPPING, "lowerneck": "neck"}, "two joints"),
        ({k: v for k, v in MAPPING.items() if v != "leftFoot"}, "leftFoot"),
        ({**MAPPING, "l_shin": "rightLowerLeg", "r_shin": "leftLowerLeg"}, "not its descendant"),
    ],
)
def test_bad_mappings(mapping: dict[str, str], match: str) -> None:
    with pytest.raises(MotionError, match=match):
        retarget(synthetic(), SK, mapping)


def test_default_mapping_schemes() -> None:
    cg = default_mapping(
        ["Hips", "LHipJoint", "LeftHip", "LeftCollar", "LeftShoulder", "lowerneck"]
    )
    assert cg == {
        "Hips": "hips",
        "LeftHip": "leftUpperLeg",
        "LeftCollar": "leftShoulder",
        "LeftShoulder": "leftUpperArm",
    }
    asf = default_mapping(["Hips", "LowerBack", "Spine", "Spine1", "LeftShoulder", "LeftArm"])
    assert asf["Spine"] == "chest" and asf["LeftShoulder"] == "leftShoulder"
    assert asf["LeftArm"] == "leftUpperArm" and asf["LowerBack"] == "spine"
    mix = default_mapping(
        ["mixamorig:Hips", "mixamorig:Spine", "mixamorig:Spine2", "mixamorig:LeftUpLeg"]
    )
    assert mix == {
        "mixamorig:Hips": "hips",
        "mixamorig:Spine": "spine",
        "mixamorig:Spine2": "upperChest",
        "mixamorig:LeftUpLeg": "leftUpperLeg",
    }


def test_fk_of_the_rest_pose_is_the_skeleton_rest() -> None:
    pose = Pose(np.array(SK.bone("hips").offset))
    got = world_joint_positions(pose, SK)
    for b, p in SK.rest_positions().items():
        np.testing.assert_allclose(got[b], p, atol=1e-12)
    turned = Pose(np.zeros(3), {"hips": qaxis("x", np.array(np.pi / 2))})  # x, y, z -> x, -z, y
    tail = SK.bone("hips").tail
    tip = world_tip_positions(turned, SK)["hips"]
    np.testing.assert_allclose(tip, [tail[0], -tail[2], tail[1]], atol=1e-12)
    off = SK.bone("leftUpperLeg").offset
    joint = world_joint_positions(turned, SK)["leftUpperLeg"]
    np.testing.assert_allclose(joint, [off[0], -off[2], off[1]], atol=1e-12)


# --- the CMU walk ---------------------------------------------------------------------------------


Walk = tuple[Clip, dict[str, np.ndarray], dict[str, np.ndarray]]


@pytest.fixture(scope="module")
def walk() -> Walk:
    clip = load_bvh(CMU)
    return clip, clip_joint_positions(clip, SK), clip_tip_positions(clip, SK)


@needs_cmu
def test_cmu_drives_every_pliant_bone(walk: Walk) -> None:
    clip, _, _ = walk
    assert clip.bones == SK.names
    assert clip.n_frames == 994 and clip.frame_time == pytest.approx(1 / 120, rel=1e-3)
    assert clip.source == str(CMU) and not clip.loop


@needs_cmu
def test_cmu_feet_reach_the_floor(walk: Walk) -> None:
    _, joints, tips = walk
    for side in ("left", "right"):
        low = np.min(
            [joints[side + "Foot"][:, 2], joints[side + "Toes"][:, 2], tips[side + "Toes"][:, 2]]
        )
        assert abs(low) < 0.04, side


@needs_cmu
def test_cmu_body_shape(walk: Walk) -> None:
    clip, joints, _ = walk
    assert np.all(joints["head"][:, 2] > joints["hips"][:, 2] + 0.2)
    assert 0.8 < clip.root_positions[0, 2] < 1.0  # standing, at Pliant's scale
    for side in ("left", "right"):  # CMU's rest arms hang down: so do ours, not a T pose
        assert joints[side + "Hand"][0, 2] < joints[side + "UpperArm"][0, 2] - 0.25
    assert joints["leftHand"][0, 1] > joints["rightHand"][0, 1]  # left stays left
    assert joints["leftFoot"][0, 1] > joints["rightFoot"][0, 1]


@needs_cmu
def test_cmu_walks_along_x(walk: Walk) -> None:
    clip, _, _ = walk
    np.testing.assert_allclose(clip.root_positions[0, :2], [0.0, 0.0], atol=1e-12)
    left = qrot(clip.rotations[0, 0], np.array([0.0, 1.0, 0.0]))
    assert left[1] > 0.95 and abs(left[0]) < 1e-9  # first frame faces +X: its left is +Y
    dx, dy = clip.root_positions[-1, :2] - clip.root_positions[0, :2]
    assert dx > 1.5 and abs(dy) < 0.3 * dx


@needs_cmu
def test_cmu_knee_and_elbow_angles_are_the_sources(walk: Walk) -> None:
    _, joints, _ = walk
    motion = read_bvh(CMU).to_source_motion()
    pos = motion.world_positions(motion.world_rotations())

    def src(name: str) -> np.ndarray:
        out: np.ndarray = pos[:, motion.names.index(name)]
        return out

    def angle(a: np.ndarray, b: np.ndarray) -> np.ndarray:
        out: np.ndarray = np.degrees(np.arccos(np.clip(np.sum(_unit(a) * _unit(b), -1), -1, 1)))
        return out

    chains = [
        (("LeftHip", "LeftKnee", "LeftAnkle"), ("leftUpperLeg", "leftLowerLeg", "leftFoot")),
        (("RightHip", "RightKnee", "RightAnkle"), ("rightUpperLeg", "rightLowerLeg", "rightFoot")),
        (("LeftShoulder", "LeftElbow", "LeftWrist"), ("leftUpperArm", "leftLowerArm", "leftHand")),
        (
            ("RightShoulder", "RightElbow", "RightWrist"),
            ("rightUpperArm", "rightLowerArm", "rightHand"),
        ),
    ]
    for (a, b, c), (ta, tb, tc) in chains:
        want = angle(src(b) - src(a), src(c) - src(b))
        got = angle(joints[tb] - joints[ta], joints[tc] - joints[tb])
        assert np.max(np.abs(got - want)) < 0.01, b
        assert np.max(want) > 60.0  # the limbs really bend in this clip


@needs_cmu
def test_cmu_elbows_and_wrists_are_where_the_bvh_puts_them(avatar: AvatarModel) -> None:
    # through the avatar's own hinges and ranges (what the servos get), against the BVH's
    # forward kinematics: the directions from each shoulder to its elbow and its wrist
    clip = load_bvh(CMU)
    motion = read_bvh(CMU).to_source_motion()
    mapping = default_mapping(motion.names)
    src = {bone: motion.names.index(joint) for joint, bone in mapping.items()}
    pos = motion.world_positions(motion.world_rotations())  # (F, J, 3) BVH units and axes
    model, data = avatar.compile()
    body = {b: model.body(b).id for b in SK.names}
    got, want = [], []
    near = None
    for f in range(clip.n_frames):
        near = pose_angles(avatar, clip.pose_at(f * clip.frame_time), near)
        data.qpos[:] = avatar.clamp(near)
        mujoco.mj_kinematics(model, data)
        for side in ("left", "right"):
            for end in ("LowerArm", "Hand"):
                a, b = side + "UpperArm", side + end
                got.append(data.xpos[body[b]] - data.xpos[body[a]])
                want.append(pos[f, src[b]] - pos[f, src[a]])
    g = _unit(np.array(got))
    # the BVH's axes -> Pliant's (the retarget's own, from the rest pose), then the one
    # turn about the vertical that the retarget gives the whole clip, fitted
    axes, _ = _axes(motion.rest_positions(), src, "cmu")
    w = _unit(np.array(want) @ axes.T)
    yaw = np.arctan2(np.sum(w[:, 0] * g[:, 1] - w[:, 1] * g[:, 0]), np.sum(w[:, :2] * g[:, :2]))
    c, s = np.cos(yaw), np.sin(yaw)
    rot = np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])  # row vectors: w @ rot
    err = np.degrees(np.arccos(np.clip(np.sum((w @ rot) * g, axis=1), -1.0, 1.0)))
    assert err.max() < 5.0, f"{err.max():.1f} deg"
    swing = np.sum(w.reshape(-1, 4, 3) * w[:4], axis=2)  # against the first frame's
    assert np.degrees(np.arccos(np.clip(swing.min(), -1.0, 1.0))) > 20.0  # the arms do move
