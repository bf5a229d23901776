"""The VRM reader on both shared files (VRM 0.x and 1.0) and on broken ones."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

from pliant.shared.skeleton import BONE_PARENTS
from pliant.shared.vrm.errors import VrmError
from pliant.shared.vrm.humanoid import VRM_REQUIRED
from pliant.shared.vrm.limits import MAX_VERTICES, MAX_VRM_BYTES
from pliant.shared.vrm.reader import read_vrm, read_vrm_bytes

from . import files


def test_godette_is_vrm0_facing_minus_z_with_its_optional_bones(godette_path: str) -> None:
    vrm = read_vrm(godette_path)
    assert vrm.version == "0.x"
    assert vrm.facing == -1
    assert set(VRM_REQUIRED) <= set(vrm.mapped)
    # Godette has chest, neck, shoulders and toes, but no upperChest
    for bone in ("chest", "neck", "leftShoulder", "rightShoulder", "leftToes", "rightToes"):
        assert bone in vrm.mapped
    assert "upperChest" not in vrm.skeleton
    assert vrm.synthesized == ()
    assert vrm.mesh is not None and len(vrm.mesh.vertices) > 1000


def test_robot_is_vrm1_facing_plus_z_without_a_skin(robot_path: str) -> None:
    vrm = read_vrm(robot_path)
    assert vrm.version == "1.0"
    assert vrm.facing == 1
    assert set(VRM_REQUIRED) <= set(vrm.mapped)
    assert len(vrm.mapped) == 21  # all of Pliant's bones but upperChest
    assert vrm.mesh is None  # its gizmos are not a skin


@pytest.mark.parametrize("which", ["godette_path", "robot_path"])
def test_rest_pose_is_a_t_pose_in_pliants_frame(which: str, request: pytest.FixtureRequest) -> None:
    vrm = read_vrm(request.getfixturevalue(which))
    pos = vrm.skeleton.rest_positions()
    # +Y is the avatar's left, +X forward, +Z up; hips above the origin
    assert pos["leftHand"][1] > pos["leftLowerArm"][1] > pos["leftUpperArm"][1] > 0.0
    assert pos["rightHand"][1] < pos["rightLowerArm"][1] < pos["rightUpperArm"][1] < 0.0
    assert pos["head"][2] > pos["neck"][2] > pos["chest"][2] > pos["hips"][2] > pos["leftFoot"][2]
    assert pos["leftToes"][0] > pos["leftFoot"][0]  # toes point forward
    np.testing.assert_allclose(pos["hips"][:2], 0.0, atol=1e-9)
    assert pos["leftFoot"][2] > 0.0 and pos["leftToes"][2] >= 0.0
    # arms out sideways: the hand is level with the shoulder within a few cm
    assert abs(pos["leftHand"][2] - pos["leftUpperArm"][2]) < 0.05
    # every parent is Pliant's parent, or the nearest one the file has
    for b in vrm.skeleton.bones:
        p = BONE_PARENTS[b.name]
        while p is not None and p not in vrm.skeleton:
            p = BONE_PARENTS[p]
        assert b.parent == p


def test_godette_stands_on_the_floor_at_its_mesh_height(godette_path: str) -> None:
    vrm = read_vrm(godette_path)
    assert vrm.mesh is not None
    assert vrm.mesh.vertices[:, 2].min() == pytest.approx(0.0, abs=1e-9)
    assert vrm.skeleton.height == pytest.approx(vrm.mesh.vertices[:, 2].max(), abs=1e-5)
    # the robot's joints are where its file puts them (VRM 1.0: feet on y = 0)
    robot = read_vrm(str(Path(godette_path).parents[1] / "debug_robot" / "debug_robot.vrm"))
    assert robot.skeleton.rest_positions()["hips"][2] == pytest.approx(0.75)


def test_the_same_bytes_give_the_same_skeleton_and_hash(godette_path: str) -> None:
    data = Path(godette_path).read_bytes()
    a, b = read_vrm_bytes(data, "a.vrm"), read_vrm_bytes(data, "b.vrm")
    assert a.skeleton.bones == b.skeleton.bones
    assert a.sha256 == b.sha256 and len(a.sha256) == 64


def test_a_vrm1_without_chest_and_neck_gets_them_between_their_neighbours(
    robot_path: str,
) -> None:
    data = files.without_bone(robot_path, "chest")
    vrm = read_vrm_bytes(files.without_bone_bytes(data, "neck"), "bare.vrm")
    assert vrm.synthesized == ("chest", "neck")
    pos = vrm.skeleton.rest_positions()
    assert pos["spine"][2] < pos["chest"][2] < pos["neck"][2] < pos["head"][2]


# --- bad files: each refused with a message naming the file and the fault ---


def _refused(data: bytes, name: str, *fragments: str) -> None:
    with pytest.raises(VrmError) as e:
        read_vrm_bytes(data, name)
    assert str(e.value).startswith(name + ":")
    for f in fragments:
        assert f in str(e.value)


@pytest.mark.parametrize("which", ["godette_path", "robot_path"])
def test_truncated_glb(which: str, request: pytest.FixtureRequest) -> None:
    path = request.getfixturevalue(which)
    _refused(files.truncated(path), "cut.vrm", "truncated")
    _refused(files.truncated(path, 0.001), "tiny.vrm", "truncated")


def test_truncated_glb_with_a_consistent_header(godette_path: str) -> None:
    _refused(files.truncated_consistent(godette_path), "cut.vrm")


def test_not_a_glb_at_all() -> None:
    _refused(b'{"asset": {"version": "2.0"}}', "plain.gltf", "not a glTF binary")


@pytest.mark.parametrize("which", ["godette_path", "robot_path"])
def test_gltf_without_the_vrm_extension(which: str, request: pytest.FixtureRequest) -> None:
    _refused(files.without_vrm(request.getfixturevalue(which)), "plain.glb", "VRM extension")


@pytest.mark.parametrize("which", ["godette_path", "robot_path"])
@pytest.mark.parametrize("bone", ["leftHand", "hips", "rightUpperLeg"])
def test_missing_required_bone(which: str, bone: str, request: pytest.FixtureRequest) -> None:
    data = files.without_bone(request.getfixturevalue(which), bone)
    _refused(data, "lacking.vrm", "lacks required bones", bone)


def test_a_million_vertices(robot_path: str) -> None:
    data = files.with_vertices(robot_path, 1_000_000)
    assert len(data) < MAX_VRM_BYTES  # refused for its vertices, not its size
    _refused(data, "dense.vrm", "1000072 vertices", f"at most {MAX_VERTICES}")  # + its own 72


def test_a_file_of_a_gigabyte(tmp_path: Path) -> None:
    big = tmp_path / "huge.vrm"
    with open(big, "wb") as f:
        f.truncate(2**30)  # sparse: nothing is written, and the reader reads nothing
    with pytest.raises(VrmError) as e:
        read_vrm(os.fspath(big))
    assert str(e.value).startswith("huge.vrm:")
    assert str(2**30) in str(e.value)


def test_too_many_bytes_in_memory() -> None:
    _refused(b"glTF" + bytes(MAX_VRM_BYTES), "big.vrm", "bytes; at most")


def test_a_missing_file(tmp_path: Path) -> None:
    with pytest.raises(VrmError, match=r"^nothere\.vrm: cannot be read"):
        read_vrm(os.fspath(tmp_path / "nothere.vrm"))
