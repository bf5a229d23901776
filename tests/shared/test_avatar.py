"""The avatar model: masses, determinism, colliders, layout."""

from __future__ import annotations

import subprocess
import sys

import mujoco
import numpy as np
import pytest

from pliant.client.motion.qpos_pose import pose_to_qpos
from pliant.client.motion.scripted import Keyframe, KeyframeMotion
from pliant.shared.anthropometry import MASS_PERCENT, segment_masses
from pliant.shared.avatar import AvatarDescription, AvatarModel, build_avatar
from pliant.shared.errors import ConfigError, SkeletonError
from pliant.shared.room.model import AvatarEntry, Placement, compile_room
from pliant.shared.room.scene import Scene
from pliant.shared.skeleton import Bone, Skeleton, default_skeleton


def test_mass_table_sums_to_one_hundred_percent() -> None:
    assert sum(MASS_PERCENT.values()) == pytest.approx(100.0)


@pytest.mark.parametrize("total", [50.0, 72.5])
def test_model_masses_sum_to_the_configured_total(total: float) -> None:
    av = build_avatar(AvatarDescription(total_mass=total))
    model, _ = av.compile()
    assert model.body_mass.sum() == pytest.approx(total, rel=1e-6)


def test_missing_optional_bone_hands_its_mass_to_the_parent() -> None:
    bones = tuple(b for b in default_skeleton().bones if b.name not in ("upperChest",))
    bones = tuple(
        Bone(b.name, "chest" if b.parent == "upperChest" else b.parent, b.offset, b.tail)
        for b in bones
    )
    masses = segment_masses(Skeleton(bones, 1.6), 50.0)
    assert sum(masses.values()) == pytest.approx(50.0)
    assert masses["chest"] == pytest.approx(
        50.0 * (MASS_PERCENT["chest"] + MASS_PERCENT["upperChest"]) / 100
    )


def test_same_description_gives_the_same_bytes_and_hash(avatar: AvatarModel) -> None:
    again = build_avatar(AvatarDescription.from_dict(avatar.description.to_dict()))
    assert again.mjcf == avatar.mjcf
    assert again.hash == avatar.hash
    assert build_avatar(AvatarDescription(total_mass=60.0)).hash != avatar.hash


def test_hash_is_the_same_in_a_fresh_interpreter(avatar: AvatarModel) -> None:
    code = "from pliant.shared.avatar import build_avatar; print(build_avatar().hash)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == avatar.hash


def test_root_is_slides_and_hinges_and_everything_is_actuated(avatar: AvatarModel) -> None:
    model, _ = avatar.compile()
    kinds = [model.jnt_type[j] for j in range(model.njnt)]
    assert kinds[:3] == [mujoco.mjtJoint.mjJNT_SLIDE] * 3
    assert all(k == mujoco.mjtJoint.mjJNT_HINGE for k in kinds[3:])
    assert model.nu == model.nv == avatar.nv
    assert model.opt.integrator == mujoco.mjtIntegrator.mjINT_DISCRETE


def test_t_pose_has_no_self_contact_and_rests_on_the_floor(avatar: AvatarModel) -> None:
    model, data = avatar.compile()
    mujoco.mj_forward(model, data)
    assert data.ncon == 0
    lowest = min(
        data.geom_xpos[g][2] - model.geom_size[g][2]
        for g in range(model.ngeom)
        if model.geom_type[g] == mujoco.mjtGeom.mjGEOM_BOX
    )
    assert lowest == pytest.approx(0.0, abs=1e-6)


def test_colliders_stay_inside_a_human_outline(avatar: AvatarModel) -> None:
    model, data = avatar.compile()
    mujoco.mj_forward(model, data)
    top = max(data.geom_xpos[g][2] + model.geom_rbound[g] for g in range(model.ngeom))
    assert top <= 1.62  # a 1.6 m avatar: nothing pokes out above the head
    head = model.geom("head_geom").id
    assert data.geom_xpos[head][2] + model.geom_size[head][0] == pytest.approx(1.6, abs=0.02)
    width = max(abs(data.geom_xpos[g][1]) for g in range(model.ngeom))
    assert width < 0.9  # T pose finger tips about 0.8 m from the midline


def _body_pairs(model: mujoco.MjModel, data: mujoco.MjData) -> set[tuple[str, str]]:
    pairs = set()
    for c in data.contact[: data.ncon]:
        a, b = (
            model.body(model.geom_bodyid[c.geom1]).name,
            model.body(model.geom_bodyid[c.geom2]).name,
        )
        pairs.add((min(a, b), max(a, b)))
    return pairs


def test_a_hand_in_the_own_chest_is_no_contact_but_in_anothers_it_is(avatar: AvatarModel) -> None:
    # a real clip's hand inside its own body: the avatar follows its performer through it
    hand_on_chest = KeyframeMotion(
        (Keyframe(0.0, {"rightUpperArm": [-60, 0, 70], "rightLowerArm": [150, 0]}),)
    )
    q = pose_to_qpos(avatar, hand_on_chest.pose_at(0.0))
    model, data = avatar.compile()
    data.qpos[:] = q
    mujoco.mj_forward(model, data)
    assert _body_pairs(model, data) == set()  # nothing of its own touches
    # another avatar facing it, 0.2 m away: the same hand lands in its chest
    facing = Placement(x=0.2, yaw=np.pi)
    room = compile_room(Scene(), [AvatarEntry(1, avatar), AvatarEntry(2, avatar, placement=facing)])
    d = mujoco.MjData(room.model)
    d.qpos[room.avatars[1].qpos] = q
    mujoco.mj_forward(room.model, d)
    pairs = _body_pairs(room.model, d)
    assert ("p1/rightHand", "p2/chest") in pairs, pairs
    assert all(a[:3] != b[:3] for a, b in pairs), pairs  # still nothing within one avatar


def test_pose_targets_are_clamped_to_joint_ranges(avatar: AvatarModel) -> None:
    motion = KeyframeMotion((Keyframe(0.0, {"leftLowerLeg": [-90]}),))  # a knee bent backwards
    q = pose_to_qpos(avatar, motion.pose_at(0.0))
    j = avatar.joint_names.index("leftLowerLeg_ry")
    assert q[j] == pytest.approx(0.0)


def test_bad_descriptions_are_refused_with_a_reason() -> None:
    with pytest.raises(ConfigError, match="total_mass"):
        AvatarDescription(total_mass=-3.0)
    d = AvatarDescription().to_dict()
    d["bones"] = d["bones"][1:]
    with pytest.raises(SkeletonError, match="hips"):
        AvatarDescription.from_dict(d)
    d = AvatarDescription().to_dict()
    d["bones"][3]["offset"] = [0.0, "x"]
    with pytest.raises(SkeletonError):
        AvatarDescription.from_dict(d)
    bones = list(default_skeleton().bones)
    bones.append(Bone("tail", "hips", (0, 0, 0.1), (0, 0, 0.1)))
    with pytest.raises(SkeletonError, match="tail"):
        Skeleton(tuple(bones), 1.6)


def test_torque_limits_are_positive_and_cover_holding_the_arm(avatar: AvatarModel) -> None:
    assert np.all(avatar.torque_limit > 0)
    j = avatar.joint_names.index("rightUpperArm_rx")
    # the whole arm held horizontally: about 2.5 kg at 0.3 m
    assert avatar.torque_limit[j] > 2.5 * 9.81 * 0.3
