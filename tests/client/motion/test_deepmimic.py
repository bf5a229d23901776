"""DeepMimic clips: the real pybullet clips, synthetic frames with known answers, broken files."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from pliant.client.motion.deepmimic import (
    MAPPING,
    UnnormalisedWarning,
    deepmimic_source,
    load_deepmimic,
)
from pliant.client.motion.fk import clip_joint_positions, clip_tip_positions
from pliant.client.motion.pose import Clip, compose_world
from pliant.client.motion.quat_batch import qmul
from pliant.client.motion.retarget import retarget
from pliant.shared.errors import MotionError
from pliant.shared.skeleton import default_skeleton

MOCAP = Path(__file__).resolve().parents[3].parent / "shared" / "mocap" / "deepmimic"
WALK = MOCAP / "humanoid3d_walk.txt"
PUNCH = MOCAP / "humanoid3d_punch.txt"
needs_clips = pytest.mark.skipif(not WALK.exists(), reason=f"reference clips {MOCAP} not present")

SK = default_skeleton()
FIRST_FRAME_LINE = 5  # in the real files and in `text` below: "{", "Loop", "Frames", "[", frame 0
REST = [1.0, 0.0, 0.0, 0.0]
SOLE_HEIGHT = 0.25 * (1.686184 + 1.639480 + 0.2)  # root height [m] with straight legs, URDF


def frame(**joints: list[float] | float) -> list[float]:
    """One 44-value frame at the rest pose, soles on the floor, with some joints overridden."""
    parts: dict[str, list[float] | float] = {
        "dur": 1 / 30,
        "pos": [0.0, SOLE_HEIGHT, 0.0],
        "root": REST,
        "chest": REST,
        "neck": REST,
        "right_hip": REST,
        "right_knee": 0.0,
        "right_ankle": REST,
        "right_shoulder": REST,
        "right_elbow": 0.0,
        "left_hip": REST,
        "left_knee": 0.0,
        "left_ankle": REST,
        "left_shoulder": REST,
        "left_elbow": 0.0,
    }
    parts |= joints
    out: list[float] = []
    for v in parts.values():
        out.extend(v if isinstance(v, list) else [v])
    assert len(out) == 44
    return out


def text(frames: list[list[float]], loop: str = "wrap") -> str:
    rows = ",\n".join(json.dumps(f) for f in frames)
    return f'{{\n"Loop": "{loop}",\n"Frames":\n[\n{rows}\n]\n}}\n'


def load_text(tmp_path: Path, body: str, name: str = "clip.txt") -> Clip:
    p = tmp_path / name
    p.write_text(body)
    return load_deepmimic(p)


def error(tmp_path: Path, body: str) -> MotionError:
    with pytest.raises(MotionError) as info:
        load_text(tmp_path, body, "bad.txt")
    assert info.value.source == str(tmp_path / "bad.txt")
    return info.value


def positions(clip: Clip) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    return clip_joint_positions(clip, SK), clip_tip_positions(clip, SK)


# --- the real clips -------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def walk() -> Clip:
    return load_deepmimic(WALK)


@needs_clips
def test_walk_clip_header(walk: Clip) -> None:
    assert walk.n_frames == 39 and walk.loop
    assert walk.frame_time == pytest.approx(0.033332)
    assert set(walk.bones) >= {"hips", "spine", "chest", "upperChest", "neck", "leftFoot"}
    assert "leftHand" not in walk.bones and "head" not in walk.bones


@needs_clips
def test_walk_advances_along_x_with_feet_on_the_floor(walk: Clip) -> None:
    np.testing.assert_allclose(walk.root_positions[0, :2], 0.0, atol=1e-12)
    dx, dy = walk.root_positions[-1, :2]
    assert dx > 0.8 and abs(dy) < 0.1 * dx
    assert np.all(np.diff(walk.root_positions[:, 0]) > 0)
    joints, tips = positions(walk)
    for side in ("left", "right"):
        low = np.min([joints[side + "Foot"][:, 2], tips[side + "Toes"][:, 2]])
        assert abs(low) < 0.03, side
    assert np.all(joints["head"][:, 2] > joints["hips"][:, 2] + 0.3)
    assert np.all(joints["leftUpperLeg"][:, 1] > joints["rightUpperLeg"][:, 1])
    assert np.all(joints["leftHand"][:, 2] < joints["leftUpperArm"][:, 2] - 0.3)  # arms down


@needs_clips
def test_punch_reaches_forward(tmp_path: Path) -> None:
    clip = load_deepmimic(PUNCH)
    assert not clip.loop and clip.n_frames == 65
    joints, _ = positions(clip)
    # Forward is +X, where the first frame faces and the punch goes (the pelvis turns on the way).
    reach = joints["rightHand"][:, 0] - joints["upperChest"][:, 0]
    assert reach[0] < 0.0 and reach.max() > 0.5
    assert joints["rightHand"][np.argmax(reach), 2] > joints["upperChest"][np.argmax(reach), 2]
    assert abs(np.min([joints["leftFoot"][:, 2], joints["rightFoot"][:, 2]])) < 0.1


@needs_clips
@pytest.mark.parametrize(("name", "loop"), [("run", True), ("dance_a", True)])
def test_other_clips_load(name: str, loop: bool) -> None:
    clip = load_deepmimic(MOCAP / f"humanoid3d_{name}.txt")
    assert clip.loop is loop and clip.n_frames > 10


@needs_clips
def test_chest_is_shared_by_the_three_spine_bones(walk: Clip) -> None:
    motion, loop = deepmimic_source(WALK.read_text(), "walk")
    whole = retarget(motion, SK, MAPPING, loop=loop, aligned=("leftFoot", "rightFoot"))
    k = [walk.bones.index(b) for b in ("spine", "chest", "upperChest")]
    np.testing.assert_allclose(walk.rotations[:, k[0]], walk.rotations[:, k[1]])
    np.testing.assert_allclose(walk.rotations[:, k[0]], walk.rotations[:, k[2]])
    three = qmul(qmul(walk.rotations[:, k[0]], walk.rotations[:, k[1]]), walk.rotations[:, k[2]])
    one = whole.rotations[:, whole.bones.index("spine")]
    np.testing.assert_allclose(np.abs(np.sum(three * one, axis=1)), 1.0, atol=1e-9)
    for i in (0, 17, 38):
        a = compose_world(walk.pose_at(i * walk.frame_time))
        b = compose_world(whole.pose_at(i * whole.frame_time))
        for bone in ("neck", "head", "leftUpperArm", "rightLowerArm"):
            assert abs(abs(float(np.dot(a[bone], b[bone]))) - 1.0) < 1e-9, bone


# --- synthetic frames -----------------------------------------------------------------------------


def test_rest_pose_hangs_the_arms_and_keeps_the_rest(tmp_path: Path) -> None:
    clip = load_text(tmp_path, text([frame()]))
    joints, tips = positions(clip)
    rest = SK.rest_positions()
    for side in ("left", "right"):
        arm = joints[side + "Hand"][0] - joints[side + "UpperArm"][0]
        np.testing.assert_allclose(arm[:2], 0.0, atol=1e-9)
        assert arm[2] < -0.45
        foot = joints[side + "Foot"][0] - joints["hips"][0]
        np.testing.assert_allclose(foot, rest[side + "Foot"] - rest["hips"], atol=1e-9)
        np.testing.assert_allclose(clip.rotations[0, clip.bones.index(side + "Foot")], REST)
    low = min(float(tips["leftToes"][0, 2]), float(joints["leftToes"][0, 2]))
    assert low == pytest.approx(rest["leftToes"][2], abs=1e-9)  # flat feet on the floor


def test_knees_bend_back_and_elbows_forward(tmp_path: Path) -> None:
    bent = frame(left_knee=-1.0, right_knee=-1.0, left_elbow=1.0, right_elbow=1.0)
    joints, _ = positions(load_text(tmp_path, text([frame(), bent])))
    for side in ("left", "right"):
        assert joints[side + "Foot"][1, 0] < joints[side + "LowerLeg"][1, 0] - 0.2
        assert joints[side + "Hand"][1, 0] > joints[side + "LowerArm"][1, 0] + 0.15


def test_axes_y_up_x_forward_z_right(tmp_path: Path) -> None:
    frames = [frame(pos=[0.0, 0.88, 0.0]), frame(pos=[1.0, 1.0, -0.5])]
    clip = load_text(tmp_path, text(frames))
    rest = SK.rest_positions()
    scale = float(
        np.linalg.norm(rest["leftLowerLeg"] - rest["leftUpperLeg"])
        + np.linalg.norm(rest["leftFoot"] - rest["leftLowerLeg"])
    ) / (0.25 * (1.686184 + 1.639480))
    step = clip.root_positions[1] - clip.root_positions[0]
    np.testing.assert_allclose(step, scale * np.array([1.0, 0.5, 0.12]), atol=1e-9)
    joints, _ = positions(clip)
    assert joints["leftUpperLeg"][0, 1] > 0 > joints["rightUpperLeg"][0, 1]


def test_loop_flag(tmp_path: Path) -> None:
    assert load_text(tmp_path, text([frame()], loop="wrap")).loop
    assert not load_text(tmp_path, text([frame()], loop="none")).loop


# --- broken files ---------------------------------------------------------------------------------


@needs_clips
def test_real_file_with_a_short_frame(tmp_path: Path) -> None:
    lines = WALK.read_text().splitlines()
    i = 7
    line = FIRST_FRAME_LINE + i
    values = lines[line - 1].rstrip().rstrip(",").rstrip("]").split(",")
    lines[line - 1] = ",".join(values[:-1]) + "],"
    e = error(tmp_path, "\n".join(lines))
    assert e.line == line and f"frame {i} has 43 values, expected 44" in str(e)
    assert f"bad.txt:{line}:" in str(e)


@needs_clips
def test_real_file_truncated(tmp_path: Path) -> None:
    lines = WALK.read_text().splitlines()
    e = error(tmp_path, "\n".join(lines[:20]) + "\n" + lines[20][:50])
    assert e.line == 21 and "malformed JSON" in str(e)


def test_malformed_json_names_the_line(tmp_path: Path) -> None:
    body = text([frame()] * 5).splitlines()
    body[FIRST_FRAME_LINE + 2] = body[FIRST_FRAME_LINE + 2].replace(",", "", 1)
    e = error(tmp_path, "\n".join(body))
    assert e.line == FIRST_FRAME_LINE + 3
    with pytest.raises(json.JSONDecodeError) as info:
        json.loads("\n".join(body))
    assert info.value.lineno == e.line


def test_wrong_frame_length(tmp_path: Path) -> None:
    frames = [frame() for _ in range(8)]
    frames[5] = [*frames[5], 0.0]
    e = error(tmp_path, text(frames))
    assert e.line == FIRST_FRAME_LINE + 5 and "frame 5 has 45 values" in str(e)


def test_nan_and_non_numbers(tmp_path: Path) -> None:
    frames = [frame() for _ in range(4)]
    frames[2][10] = float("nan")
    e = error(tmp_path, text(frames))
    assert e.line == FIRST_FRAME_LINE + 2 and "frame 2, value 10 is nan" in str(e)
    body = text([frame(), frame()]).replace(json.dumps(SOLE_HEIGHT), '"high"', 1)
    e = error(tmp_path, body)
    assert e.line == FIRST_FRAME_LINE and "'high' is not a number" in str(e)


def test_an_unnormalised_file_loads_renormalised_with_a_count_in_a_warning(
    tmp_path: Path,
) -> None:
    # as a stock clip of the collection: hip quaternions of norm down to 0.58 over 13 frames
    bent = np.array([np.cos(0.3), 0.0, np.sin(0.3), 0.0])
    frames = [frame(right_hip=list(bent)) for _ in range(20)]
    for i, k in enumerate(range(4, 17)):
        frames[k] = frame(right_hip=list(bent * (0.58 + 0.01 * i)))
    with pytest.warns(UnnormalisedWarning, match=r"right_hip rotation renormalised in 13 frames"):
        clip = load_text(tmp_path, text(frames))
    np.testing.assert_allclose(np.linalg.norm(clip.rotations, axis=-1), 1.0)
    # normalised, the scaled frames are the same rotation as the others
    k = clip.bones.index("rightUpperLeg")
    np.testing.assert_allclose(np.abs(clip.rotations[:, k] @ clip.rotations[0, k]), 1.0)
    ok = [frame(left_ankle=[1.02, 0.0, 0.0, 0.0])]  # small drift: renormalised, no word
    clip = load_text(tmp_path, text(ok))
    np.testing.assert_allclose(np.linalg.norm(clip.rotations, axis=-1), 1.0)


def test_a_zero_quaternion_is_refused(tmp_path: Path) -> None:
    frames = [frame(), frame(left_ankle=[0.0, 0.0, 0.0, 0.0])]
    e = error(tmp_path, text(frames))
    assert e.line == FIRST_FRAME_LINE + 1 and "left_ankle" in str(e) and "zero" in str(e)


def test_structure_errors(tmp_path: Path) -> None:
    assert "'Frames'" in str(error(tmp_path, '{"Loop": "wrap"}'))
    assert "empty" in str(error(tmp_path, '{"Loop": "wrap", "Frames": []}'))
    assert "'Frames'" in str(error(tmp_path, "[1, 2, 3]"))
    uneven = [frame(dur=1 / 30), frame(dur=1 / 30), frame(dur=1 / 60), frame(dur=0.0)]
    e = error(tmp_path, text(uneven))
    assert "fixed frame rate" in str(e) and e.line == FIRST_FRAME_LINE + 2
    with pytest.raises(MotionError, match=r"absent\.txt"):
        load_deepmimic(tmp_path / "absent.txt")
