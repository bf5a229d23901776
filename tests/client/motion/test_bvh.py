"""BVH parsing: the real CMU file, broken copies of it, and a write/parse round trip."""

from __future__ import annotations

import math
import string
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from pliant.client.motion.bvh import CHANNEL_NAMES, BvhFile, BvhJoint, load_bvh, parse_bvh, read_bvh
from pliant.shared.errors import MotionError
from pliant.shared.rotations import quat_from_euler

MOCAP = Path(__file__).resolve().parents[3].parent / "shared" / "mocap"
CMU = MOCAP / "bvh" / "cmu_131_01.bvh"

pytestmark = pytest.mark.skipif(not CMU.exists(), reason=f"reference clip {CMU} not present")

# Lines of the CMU file (1-based): the hierarchy ends at 184, MOTION is 185,
# frame k (0-based) is on line 188 + k; 994 frames, so the last line is 1181.
MOTION_LINE = 185
FIRST_FRAME_LINE = 188


@pytest.fixture(scope="module")
def cmu() -> BvhFile:
    return read_bvh(CMU)


@pytest.fixture(scope="module")
def cmu_lines() -> list[str]:
    return CMU.read_text().splitlines()


def _broken(tmp_path: Path, lines: list[str], name: str = "broken.bvh") -> Path:
    p = tmp_path / name
    p.write_text("\n".join(lines) + "\n")
    return p


def _error(path: Path) -> MotionError:
    with pytest.raises(MotionError) as info:
        read_bvh(path)
    return info.value


# --- the real file ------------------------------------------------------------------------------


def test_cmu_hierarchy(cmu: BvhFile) -> None:
    names = cmu.names
    assert names[0] == "Hips"
    for n in ["LHipJoint", "LeftHip", "LeftKnee", "LeftAnkle", "LeftToe", "lowerback", "Chest"]:
        assert n in names
    for n in ["Chest2", "lowerneck", "Neck", "Head", "LeftCollar", "LeftShoulder", "LeftWrist"]:
        assert n in names
    assert len(names) == 31 and cmu.offsets.shape == (31, 3) and cmu.parents[0] == -1
    parent = {j.name: names[j.parent] if j.parent >= 0 else None for j in cmu.joints}
    assert parent["LeftHip"] == "LHipJoint"
    assert parent["LHipJoint"] == "Hips"
    assert parent["LeftShoulder"] == "LeftCollar"
    assert parent["Neck"] == "lowerneck"
    joint = {j.name: j for j in cmu.joints}
    assert joint["LeftKnee"].offset == (2.49329, -6.85026, 0.0)
    assert joint["LeftToe"].end_site == (0.0, -0.0, 1.13491)
    assert joint["LeftKnee"].end_site is None
    # The file mixes rotation orders: spine and legs Z-Y-X, arms Z-X-Y.
    assert joint["Hips"].channels == (
        "Xposition",
        "Yposition",
        "Zposition",
        "Zrotation",
        "Yrotation",
        "Xrotation",
    )
    assert joint["LeftKnee"].channels == ("Zrotation", "Yrotation", "Xrotation")
    assert joint["LeftElbow"].channels == ("Zrotation", "Xrotation", "Yrotation")


def test_cmu_motion(cmu: BvhFile) -> None:
    assert cmu.frames.shape == (994, 6 + 3 * 30)
    assert cmu.frame_time == pytest.approx(1 / 120, rel=1e-3)
    assert cmu.frames[0, :3].tolist() == [5.23, 16.9002, -33.8986]
    assert cmu.frames[-1, 0] == pytest.approx(2.2348)
    np.testing.assert_allclose(cmu.root_positions()[0], [5.23, 16.9002, -33.8986])


@pytest.mark.parametrize("joint", ["LeftKnee", "LeftElbow", "Hips"])
def test_local_rotations_follow_each_joints_channel_order(cmu: BvhFile, joint: str) -> None:
    k = cmu.names.index(joint)
    j = cmu.joints[k]
    c0 = cmu.columns()[k]
    rot = [(i, ch) for i, ch in enumerate(j.channels) if ch.endswith("rotation")]
    axes = "".join(ch[0].lower() for _, ch in rot)
    q = cmu.local_rotations()
    for frame in (0, 500, 993):
        angles = np.radians([cmu.frames[frame, c0 + i] for i, _ in rot])
        want = quat_from_euler(axes, angles)
        got = q[frame, k]
        assert abs(abs(float(np.dot(got, want))) - 1.0) < 1e-12


# --- broken copies --------------------------------------------------------------------------------


def test_truncated_mid_frame(tmp_path: Path, cmu_lines: list[str]) -> None:
    line = FIRST_FRAME_LINE + 100
    cut = [*cmu_lines[: line - 1], cmu_lines[line - 1][:40]]
    p = _broken(tmp_path, cut)
    e = _error(p)
    assert e.source == str(p) and e.line == line
    assert f"{p}:{line}:" in str(e)
    assert "frame 100 has" in str(e) and "expected 96" in str(e)


def test_truncated_between_frames(tmp_path: Path, cmu_lines: list[str]) -> None:
    p = _broken(tmp_path, cmu_lines[: FIRST_FRAME_LINE + 9])
    e = _error(p)
    assert e.line == FIRST_FRAME_LINE + 9
    assert "10 of 994 frames" in str(e) and str(p) in str(e)


def test_truncated_in_hierarchy(tmp_path: Path, cmu_lines: list[str]) -> None:
    p = _broken(tmp_path, cmu_lines[:100])
    e = _error(p)
    assert e.line == 100 and f"{p}:100:" in str(e)
    assert "LeftShoulder" in str(e)  # the innermost joint still open


def test_missing_motion_section(tmp_path: Path, cmu_lines: list[str]) -> None:
    p = _broken(tmp_path, cmu_lines[: MOTION_LINE - 1])
    e = _error(p)
    assert "missing MOTION" in str(e) and e.source == str(p) and e.line == MOTION_LINE - 1


def test_garbage_token_in_frame(tmp_path: Path, cmu_lines: list[str]) -> None:
    lines = list(cmu_lines)
    line = FIRST_FRAME_LINE + 7
    values = lines[line - 1].split()
    values[12] = "1.2.3"
    lines[line - 1] = " ".join(values)
    e = _error(_broken(tmp_path, lines))
    assert e.line == line and "'1.2.3' is not a number" in str(e)


def test_garbage_in_offset(tmp_path: Path, cmu_lines: list[str]) -> None:
    lines = list(cmu_lines)
    assert lines[15].strip().startswith("OFFSET 2.49329")  # line 16: LeftKnee's offset
    lines[15] = "\t\t\t\tOFFSET 2.49329 oops 0.00000"
    e = _error(_broken(tmp_path, lines))
    assert e.line == 16 and "'oops'" in str(e) and "LeftKnee" in str(e)


@pytest.mark.parametrize("token", ["nan", "NaN", "inf", "-inf"])
def test_non_finite_value_in_frame(tmp_path: Path, cmu_lines: list[str], token: str) -> None:
    lines = list(cmu_lines)
    line = FIRST_FRAME_LINE + 300
    values = lines[line - 1].split()
    values[40] = token
    lines[line - 1] = " ".join(values)
    p = _broken(tmp_path, lines)
    e = _error(p)
    assert e.line == line and f"{p}:{line}:" in str(e) and "frame 300" in str(e)


@pytest.mark.parametrize("delta", [-1, 1])
def test_wrong_channel_count(tmp_path: Path, cmu_lines: list[str], delta: int) -> None:
    lines = list(cmu_lines)
    line = FIRST_FRAME_LINE + 500
    values = lines[line - 1].split()
    values = values[:-1] if delta < 0 else [*values, "0.0"]
    lines[line - 1] = " ".join(values)
    e = _error(_broken(tmp_path, lines))
    assert e.line == line and f"has {96 + delta} values, expected 96" in str(e)


def test_bad_channel_name_and_count(tmp_path: Path, cmu_lines: list[str]) -> None:
    lines = list(cmu_lines)
    lines[8] = "\t\tCHANNELS 3 Zrotation Yrotation Wrotation"  # line 9: LHipJoint
    e = _error(_broken(tmp_path, lines))
    assert e.line == 9 and "'Wrotation'" in str(e)
    lines = list(cmu_lines)
    lines[8] = "\t\tCHANNELS 2 Zrotation Yrotation Xrotation"
    e = _error(_broken(tmp_path, lines))
    assert e.line == 9 and "'Xrotation'" in str(e)


def test_frame_count_and_time_headers(tmp_path: Path, cmu_lines: list[str]) -> None:
    lines = list(cmu_lines)
    lines[MOTION_LINE] = "Frames: many"
    e = _error(_broken(tmp_path, lines))
    assert e.line == MOTION_LINE + 1 and "'many'" in str(e)
    lines = list(cmu_lines)
    lines[MOTION_LINE + 1] = "Frame Time: -1"
    e = _error(_broken(tmp_path, lines))
    assert e.line == MOTION_LINE + 2
    lines = list(cmu_lines)
    lines[MOTION_LINE] = "Frames: 10"
    e = _error(_broken(tmp_path, lines))
    assert e.line == FIRST_FRAME_LINE + 10 and "more frame lines" in str(e)


def test_unreadable_files(tmp_path: Path) -> None:
    e = _error(tmp_path / "absent.bvh")
    assert "absent.bvh" in str(e)
    p = tmp_path / "binary.bvh"
    p.write_bytes(b"\xff\xfe\x00HIERARCHY")
    assert "binary.bvh" in str(_error(p))


def test_unknown_joint_in_mapping(tmp_path: Path) -> None:
    with pytest.raises(MotionError, match="NoSuchJoint") as info:
        load_bvh(CMU, mapping={"NoSuchJoint": "hips", "Hips": "spine"})
    assert info.value.source == str(CMU)


# --- round trip and robustness -----------------------------------------------------------------


def write_bvh(b: BvhFile) -> str:
    """A minimal BVH writer: exact float reprs, children in joint order, End Site last."""
    children: dict[int, list[int]] = {i: [] for i in range(len(b.joints))}
    for i, j in enumerate(b.joints):
        if j.parent >= 0:
            children[j.parent].append(i)
    out = ["HIERARCHY"]

    def vec(v: tuple[float, float, float]) -> str:
        return " ".join(repr(float(x)) for x in v)

    def emit(i: int, depth: int) -> None:
        j, ind = b.joints[i], "\t" * depth
        out.append(f"{ind}{'ROOT' if j.parent < 0 else 'JOINT'} {j.name}")
        out.append(ind + "{")
        out.append(f"{ind}\tOFFSET {vec(j.offset)}")
        out.append(f"{ind}\tCHANNELS {len(j.channels)} {' '.join(j.channels)}".rstrip())
        for c in children[i]:
            emit(c, depth + 1)
        if j.end_site is not None:
            out.extend([f"{ind}\tEnd Site", f"{ind}\t{{", f"{ind}\t\tOFFSET {vec(j.end_site)}"])
            out.append(f"{ind}\t}}")
        out.append(ind + "}")

    emit(0, 0)
    out += ["MOTION", f"Frames: {b.n_frames}", f"Frame Time: {b.frame_time!r}"]
    out += [" ".join(repr(float(v)) for v in row) for row in b.frames]
    return "\n".join(out) + "\n"


FINITE = st.floats(-1e6, 1e6, allow_nan=False, allow_infinity=False)
VEC3 = st.tuples(FINITE, FINITE, FINITE)
CHANNEL_LISTS = st.permutations(CHANNEL_NAMES).flatmap(
    lambda p: st.integers(0, 6).map(lambda k: tuple(p[:k]))
)
NAME_TAILS = st.text(string.ascii_letters + string.digits + "_:.-", max_size=6)


@st.composite
def bvh_files(draw: st.DrawFn) -> BvhFile:
    n = draw(st.integers(1, 7))
    parents = [-1]
    for i in range(1, n):  # parent: the previous joint or one of its ancestors (file order)
        chain, k = [], i - 1
        while k >= 0:
            chain.append(k)
            k = parents[k]
        parents.append(draw(st.sampled_from(chain)))
    joints = []
    for i in range(n):
        leaf = i not in parents
        end = draw(VEC3) if leaf else draw(st.none() | VEC3)
        chans = draw(CHANNEL_LISTS)
        if i == 0 and not chans:
            chans = ("Zrotation",)
        joints.append(BvhJoint(f"j{i}{draw(NAME_TAILS)}", parents[i], draw(VEC3), chans, end))
    c = sum(len(j.channels) for j in joints)
    frames = draw(arrays(np.float64, (draw(st.integers(1, 4)), c), elements=FINITE))
    ft = draw(st.floats(1e-4, 1.0))
    return BvhFile(tuple(joints), frames, ft, "synthetic")


@settings(max_examples=150, deadline=None)
@given(bvh_files())
def test_round_trip(b: BvhFile) -> None:
    text = write_bvh(b)
    assert parse_bvh(text, "rt.bvh") == b
    assert parse_bvh(write_bvh(parse_bvh(text)), "again") == b


SMALL = (
    "HIERARCHY\nROOT Hips\n{\n\tOFFSET 0 0 0\n\tCHANNELS 6 Xposition Yposition Zposition "
    "Zrotation Xrotation Yrotation\n\tJOINT Knee\n\t{\n\t\tOFFSET 0 -1 0\n"
    "\t\tCHANNELS 3 Zrotation Yrotation Xrotation\n\t\tEnd Site\n\t\t{\n\t\t\tOFFSET 0 -1 0\n"
    "\t\t}\n\t}\n}\nMOTION\nFrames: 2\nFrame Time: 0.1\n1 2 3 4 5 6 7 8 9\n"
    "0.5 1 1.5 2 2.5 3 3.5 4 4.5\n"
)


def test_small_file_parses() -> None:
    b = parse_bvh(SMALL, "small.bvh")
    assert b.names == ("Hips", "Knee") and b.frames.shape == (2, 9)
    assert b.joints[1].end_site == (0.0, -1.0, 0.0)


LAST_LINE_START = SMALL.rindex("0.5 1 1.5")


@settings(max_examples=200, deadline=None)
@given(st.integers(0, LAST_LINE_START + 8))
def test_any_truncation_is_a_motion_error(cut: int) -> None:
    text = SMALL[:cut]
    with pytest.raises(MotionError) as info:
        parse_bvh(text, "cut.bvh")
    assert info.value.source == "cut.bvh" and info.value.line is not None
    assert 1 <= info.value.line <= max(1, text.count("\n") + 1)


@settings(max_examples=200, deadline=None)
@given(st.integers(0, len(SMALL) - 1), st.sampled_from(["x", "{", "}", " ", "\n", "-", "9", "."]))
def test_any_corruption_parses_or_is_a_motion_error(pos: int, ch: str) -> None:
    text = SMALL[:pos] + ch + SMALL[pos + 1 :]
    try:
        b = parse_bvh(text, "bad.bvh")
    except MotionError as e:
        assert e.source == "bad.bvh" and e.line is not None
    else:
        assert np.all(np.isfinite(b.frames)) and math.isfinite(b.frame_time)
