"""The avatar description's checks on their own: each rule names the field or bone."""

from __future__ import annotations

import copy
from dataclasses import replace

import numpy as np
import pytest

from pliant.shared.avatar import AvatarDescription, AvatarModel
from pliant.shared.avatar_checks import check_description, check_model
from pliant.shared.errors import SkeletonError

BASE = AvatarDescription().to_dict()


def changed(**bones: dict) -> dict:
    d = copy.deepcopy(BASE)
    for b in d["bones"]:
        b.update(bones.get(b["name"], {}))
    return d


def test_the_default_description_passes() -> None:
    check_description(BASE)


@pytest.mark.parametrize(
    ("d", "words"),
    [
        ([1, 2], "must be a map"),
        ({**BASE, "colour": "red"}, "unknown avatar fields ['colour']"),
        ({k: v for k, v in BASE.items() if k != "height"}, "lacks 'height'"),
        ({**BASE, "height": 9.0}, "height 9.0 m"),
        ({**BASE, "total_mass": float("nan")}, "total_mass must be finite"),
        ({**BASE, "total_mass": True}, "total_mass must be a number"),
        ({**BASE, "bones": []}, "1 to 64 bones"),
        (changed(neck={"offset": [0, 0]}), "bone 'neck': offset must be a list of 3"),
        (changed(neck={"wings": 2}), "bone 'neck' has unknown fields ['wings']"),
        (changed(leftHand={"offset": [2.0, 0, 0]}), "bone 'leftHand': its offset is 2 m"),
        (changed(hips={"offset": [0, 0, -1.0]}), "bone 'hips': the root's offset"),
        (changed(leftToes={"tail": [0.001, 0, 0]}), "bone 'leftToes': its tail is shorter"),
        (changed(leftFoot={"tail": [0.0, 0, -0.1]}), "bone 'leftFoot': its tail must point"),
        (changed(head={"offset": [0, 0, 1.5]}), "bone 'head': its joint at rest"),
    ],
)
def test_a_bad_description_is_refused_in_words(d: object, words: str) -> None:
    with pytest.raises(SkeletonError) as e:
        check_description(d)
    assert words in str(e.value)


def test_from_dict_runs_the_checks() -> None:
    with pytest.raises(SkeletonError, match="'rightHand'"):
        AvatarDescription.from_dict(changed(rightHand={"offset": [0, -1e6, 0]}))


def test_a_model_with_bad_limits_is_refused_naming_the_bone(avatar: AvatarModel) -> None:
    check_model(avatar)
    limits = avatar.torque_limit.copy()
    j = avatar.joint_names.index("leftLowerArm_rz")
    limits[j] = np.nan
    with pytest.raises(SkeletonError, match=r"'leftLowerArm'.*torque limits"):
        check_model(replace(avatar, torque_limit=limits))
