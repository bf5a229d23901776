"""Colliders fitted to Godette's skin: inside it, one per bone, and a model that works."""

from __future__ import annotations

import json

import mujoco
import numpy as np
import pytest

from pliant.shared.avatar import AvatarDescription, build_avatar
from pliant.shared.collider import Collider
from pliant.shared.errors import SkeletonError
from pliant.shared.vrm.colliders import fit_colliders
from pliant.shared.vrm.description import DEFAULT_MASS, mass_for, vrm_description
from pliant.shared.vrm.reader import VrmAvatar, read_vrm
from pliant.shared.vrm.surface import collider_points, protrusion

MAX_PROTRUSION = 0.005  # [m] the benchmark's target


@pytest.fixture(scope="module")
def godette(godette_path: str) -> VrmAvatar:
    return read_vrm(godette_path)


@pytest.fixture(scope="module")
def fitted(godette: VrmAvatar) -> dict[str, Collider]:
    assert godette.mesh is not None
    return fit_colliders(godette.skeleton, godette.mesh)


def test_every_bone_has_a_collider_of_the_asked_shape(
    godette: VrmAvatar, fitted: dict[str, Collider]
) -> None:
    assert set(fitted) == set(godette.skeleton.names)
    for name in ("leftHand", "rightHand", "leftFoot", "rightFoot", "leftToes", "rightToes"):
        assert fitted[name].kind == "box"
    for name in ("hips", "chest", "head", "leftUpperArm", "leftLowerArm", "leftUpperLeg"):
        assert fitted[name].kind == "capsule"


def test_no_collider_comes_out_of_the_skin(godette: VrmAvatar, fitted: dict[str, Collider]) -> None:
    assert godette.mesh is not None
    tris = godette.mesh.vertices[godette.mesh.triangles]
    rest = godette.skeleton.rest_positions()
    for name, col in fitted.items():
        pts, src = collider_points(col, dense=True)
        worst = protrusion(pts + rest[name], src + rest[name], tris).max()
        assert worst <= MAX_PROTRUSION, (name, worst)


def test_a_collider_grown_out_of_the_skin_is_seen_to_protrude(
    godette: VrmAvatar, fitted: dict[str, Collider]
) -> None:
    """The measure can fail: a thigh twice as thick pokes out by centimetres."""
    assert godette.mesh is not None
    tris = godette.mesh.vertices[godette.mesh.triangles]
    col = fitted["leftUpperLeg"]
    fat = Collider(col.bone, col.kind, (2 * col.size[0], 0.0, 0.0), fromto=col.fromto)
    pts, src = collider_points(fat, dense=True)
    origin = godette.skeleton.rest_positions()["leftUpperLeg"]
    assert protrusion(pts + origin, src + origin, tris).max() > 0.01


def test_limbs_are_thick_enough_to_touch_with(fitted: dict[str, Collider]) -> None:
    # Godette is 1.5 m, big-headed: her thighs are about 10 cm across, her forearms 4
    assert fitted["leftUpperLeg"].size[0] > 0.03
    assert fitted["leftLowerArm"].size[0] > 0.012
    assert fitted["head"].size[0] > 0.1
    # mirror images
    a, b = fitted["leftUpperArm"], fitted["rightUpperArm"]
    assert a.size == pytest.approx(b.size, abs=1e-3)


def test_the_description_travels_and_builds_the_same_model(godette: VrmAvatar) -> None:
    desc = vrm_description(godette)
    assert desc.total_mass == DEFAULT_MASS
    wire = json.loads(json.dumps(desc.to_dict()))
    again = AvatarDescription.from_dict(wire)
    assert build_avatar(again).hash == build_avatar(desc).hash
    assert len(again.colliders) == len(godette.skeleton.names)


def test_the_model_builds_with_the_fitted_colliders(godette: VrmAvatar) -> None:
    # (an avatar's own colliders never touch each other: shared/avatar.py excludes them)
    model, _ = build_avatar(vrm_description(godette)).compile()
    # the colliders are the fitted ones (a box hand, not the rule's size)
    hand = model.geom("leftHand_geom")
    assert hand.type[0] == mujoco.mjtGeom.mjGEOM_BOX
    assert model.body_mass.sum() == pytest.approx(DEFAULT_MASS)


def test_mass_from_height(godette: VrmAvatar) -> None:
    h = godette.skeleton.height
    assert mass_for(h, "height") == pytest.approx(DEFAULT_MASS * (h / 1.6) ** 3, abs=1e-3)
    assert mass_for(h, 62.0) == 62.0
    desc = vrm_description(godette, "height", fit=False)
    assert desc.total_mass < DEFAULT_MASS and desc.colliders == ()


def test_the_robot_without_a_skin_keeps_rule_colliders(robot_path: str) -> None:
    desc = vrm_description(read_vrm(robot_path))
    assert desc.colliders == ()
    model, data = build_avatar(desc).compile()
    mujoco.mj_forward(model, data)
    assert model.body_mass.sum() == pytest.approx(DEFAULT_MASS)


@pytest.mark.parametrize(
    "bad",
    [
        {"bone": "hips", "kind": "cone", "size": [0.1, 0, 0], "pos": [0, 0, 0]},
        {"bone": "hips", "kind": "sphere", "size": [5.0, 0, 0], "pos": [0, 0, 0]},
        {"bone": "hips", "kind": "sphere", "size": [0.1, 0, 0], "pos": [0, 0, float("nan")]},
        {"bone": "hips", "kind": "capsule", "size": [0.1, 0, 0]},
        {"bone": "hips", "kind": "box", "size": [0.1, 0.1]},
        {"kind": "box", "size": [0.1, 0.1, 0.1]},
        {"bone": "tail", "kind": "sphere", "size": [0.1, 0, 0], "pos": [0, 0, 0]},
    ],
)
def test_bad_colliders_in_a_description_are_refused(bad: dict[str, object]) -> None:
    d = AvatarDescription().to_dict()
    d["colliders"] = [bad]
    with pytest.raises(SkeletonError):
        AvatarDescription.from_dict(d)


def test_fitted_colliders_are_the_same_every_time(
    godette: VrmAvatar, fitted: dict[str, Collider]
) -> None:
    assert godette.mesh is not None
    assert fit_colliders(godette.skeleton, godette.mesh) == fitted
    assert all(np.isfinite(c.size).all() for c in fitted.values())
