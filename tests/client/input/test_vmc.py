"""VMC over a real UDP socket on 127.0.0.1 (ephemeral port), and the Unity <-> Pliant frames."""

from __future__ import annotations

import math
import socket
from collections.abc import Iterator

import numpy as np
import pytest
from pythonosc.osc_message_builder import OscMessageBuilder

from pliant.client.input.vmc import (
    VmcReceiver,
    VmcSender,
    pliant_to_unity_position,
    pliant_to_unity_quat,
    unity_to_pliant_position,
    unity_to_pliant_quat,
)
from pliant.client.motion.pose import Pose
from pliant.shared.rotations import quat_rotate, quat_to_mat
from pliant.shared.skeleton import BONE_NAMES

DEADLINE_S = 2.0
S45 = math.sqrt(0.5)


@pytest.fixture
def receiver() -> Iterator[VmcReceiver]:
    with VmcReceiver("127.0.0.1", 0) as r:
        yield r


def send_raw(port: int, *datagrams: bytes) -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        for d in datagrams:
            s.sendto(d, ("127.0.0.1", port))


def osc(address: str, *args: str | int | float) -> bytes:
    b = OscMessageBuilder(address=address)
    for a in args:
        kind = "s" if isinstance(a, str) else "i" if isinstance(a, int) else "f"
        b.add_arg(a, kind)
    return b.build().dgram


def same_rotation(a: np.ndarray, b: np.ndarray, tol: float = 1e-6) -> bool:
    return abs(float(np.dot(a, b))) > 1.0 - tol


# ----------------------------------------------------------------------- the frames


def test_position_axes() -> None:
    # Unity (right, up, forward) -> Pliant (forward, left, up)
    assert np.array_equal(unity_to_pliant_position([1.0, 2.0, 3.0]), [3.0, -1.0, 2.0])
    assert np.array_equal(pliant_to_unity_position([3.0, -1.0, 2.0]), [1.0, 2.0, 3.0])


def test_unity_yaw_right_becomes_a_right_turn_in_pliant() -> None:
    # +90 deg about Unity +Y turns Unity +Z (forward) towards +X (right).
    q = unity_to_pliant_quat([0.0, S45, 0.0, S45])
    assert np.allclose(q, [S45, 0.0, 0.0, -S45])  # -90 deg about Pliant +Z (up)
    assert np.allclose(quat_rotate(q, np.array([1.0, 0.0, 0.0])), [0.0, -1.0, 0.0])


def test_quaternion_conversion_is_the_change_of_basis() -> None:
    # Unity composes and applies quaternions with the usual formulas, so in Unity axes a
    # rotation is quat_to_mat of (w, x, y, z); in Pliant axes it is M R M^T.
    m = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    rng = np.random.default_rng(7)
    for _ in range(20):
        x, y, z, w = rng.normal(size=4)
        n = math.sqrt(x * x + y * y + z * z + w * w)
        r_unity = quat_to_mat(np.array([w, x, y, z]) / n)
        q = unity_to_pliant_quat([x, y, z, w])
        assert np.allclose(quat_to_mat(q), m @ r_unity @ m.T)
        assert np.allclose(pliant_to_unity_quat(q), np.array([x, y, z, w]) / n)


# ------------------------------------------------------------------------ round trip


def random_pose(seed: int) -> Pose:
    rng = np.random.default_rng(seed)
    rotations = {}
    for bone in BONE_NAMES:
        q = rng.normal(size=4)
        rotations[bone] = q / np.linalg.norm(q)
    return Pose(np.array([0.31, -0.22, 0.95]), rotations)


def test_sender_to_receiver_gives_back_the_pose(receiver: VmcReceiver) -> None:
    pose = random_pose(3)
    with VmcSender("127.0.0.1", receiver.address[1]) as sender:
        sender.send_pose(pose, t=1.25)
        assert receiver.wait_for_frames(1, DEADLINE_S)
    got = receiver.latest_pose()
    assert got is not None
    assert receiver.sender_time == 1.25 and receiver.loaded is True
    assert np.allclose(got.root_position, pose.root_position, atol=1e-6)
    assert set(got.rotations) == set(BONE_NAMES)
    for bone in BONE_NAMES:
        assert same_rotation(got.rotation(bone), pose.rotation(bone)), bone
    stats = receiver.stats
    assert stats.bones == len(BONE_NAMES) and stats.malformed == 0 and stats.unknown_bones == 0


def test_hand_built_unity_messages_convert_as_derived(receiver: VmcReceiver) -> None:
    port = receiver.address[1]
    send_raw(
        port,
        osc("/VMC/Ext/Root/Pos", "root", 1.0, 0.0, 2.0, 0.0, S45, 0.0, S45),  # yaw right
        osc("/VMC/Ext/Bone/Pos", "Hips", 0.0, 0.9, 0.0, 0.0, 0.0, 0.0, 1.0),
        # +90 deg about Unity +Z (forward): Unity right (x) towards up (y)
        osc("/VMC/Ext/Bone/Pos", "LeftUpperArm", 0.1, 0.0, 0.0, 0.0, 0.0, S45, S45),
        osc("/VMC/Ext/OK", 1),
        osc("/VMC/Ext/T", 0.5),
    )
    assert receiver.wait_for_frames(1, DEADLINE_S)
    pose = receiver.latest_pose()
    assert pose is not None
    # root (1, 0, 2) in Unity is (2, -1, 0) in Pliant; the hips sit 0.9 m above it.
    assert np.allclose(pose.root_position, [2.0, -1.0, 0.9], atol=1e-6)
    assert np.allclose(quat_rotate(pose.rotation("hips"), np.array([1.0, 0.0, 0.0])), [0, -1, 0])
    arm = pose.rotation("leftUpperArm")
    assert np.allclose(arm, [S45, -S45, 0.0, 0.0], atol=1e-6)  # -90 deg about Pliant +X
    right, up = np.array([0.0, -1.0, 0.0]), np.array([0.0, 0.0, 1.0])
    assert np.allclose(quat_rotate(arm, right), up, atol=1e-6)


def test_malformed_and_unknown_messages_are_counted_and_dropped(receiver: VmcReceiver) -> None:
    port = receiver.address[1]
    good = osc("/VMC/Ext/Bone/Pos", "Head", 0.0, 0.1, 0.0, 0.0, 0.0, 0.0, 1.0)
    send_raw(
        port,
        good,
        osc("/VMC/Ext/Bone/Pos", "Neck", 0.0, 0.1, 0.0),  # too few arguments
        osc("/VMC/Ext/Bone/Pos", "Neck", 0.0, 0.1, 0.0, math.nan, 0.0, 0.0, 1.0),  # NaN
        osc("/VMC/Ext/Bone/Pos", 5, 0.0, 0.1, 0.0, 0.0, 0.0, 0.0, 1.0),  # name not a string
        osc("/VMC/Ext/Bone/Pos", "Neck", 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0),  # zero quaternion
        b"not an OSC packet",
        osc("/VMC/Ext/Bone/Pos", "LeftEye", 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0),  # not Pliant's
        osc("/VMC/Ext/Blend/Val", "A", 1.0),  # blend shapes: not used here
        osc("/VMC/Ext/T", 2.0),
    )
    assert receiver.wait_for_frames(1, DEADLINE_S)
    stats = receiver.stats
    assert stats.malformed == 5
    assert stats.unknown_bones == 1 and stats.ignored == 1 and stats.bones == 1
    pose = receiver.latest_pose()
    assert pose is not None and set(pose.rotations) == {"head", "hips"}
    assert "neck" not in pose.rotations

    # the server thread survived: a later frame still arrives
    send_raw(port, osc("/VMC/Ext/T", 3.0))
    assert receiver.wait_for_frames(2, DEADLINE_S) and receiver.sender_time == 3.0


def test_no_pose_before_any_bone(receiver: VmcReceiver) -> None:
    assert receiver.latest_pose() is None
    assert not receiver.wait_for_frames(1, 0.01)


# ---------------------------------------------------------------- frames, read once


def test_the_pose_is_that_of_the_last_complete_frame_made_once() -> None:
    # sans-I/O: datagrams straight into the receiver (its socket is never read)
    with VmcReceiver("127.0.0.1", 0) as r:
        bone = "/VMC/Ext/Bone/Pos"
        r.handle_datagram(osc(bone, "Head", 0.0, 0.1, 0.0, 0.0, 0.0, 0.0, 1.0))
        before_t = r.latest_pose()
        assert before_t is not None and r.latest_pose() is before_t  # made once
        r.handle_datagram(osc("/VMC/Ext/T", 1.0))
        first = r.latest_pose()
        assert first is not None and r.latest_pose() is first
        # half of the next frame: the pose stays the complete one, not a mixture
        r.handle_datagram(osc(bone, "Head", 0.0, 0.1, 0.0, S45, 0.0, 0.0, S45))
        assert r.latest_pose() is first
        np.testing.assert_allclose(first.rotation("head"), [1.0, 0.0, 0.0, 0.0])
        r.handle_datagram(osc("/VMC/Ext/T", 1.1))
        second = r.latest_pose()
        assert second is not None and second is not first
        np.testing.assert_allclose(second.rotation("head"), unity_to_pliant_quat([S45, 0, 0, S45]))
        assert r.stats.frames == 2 and r.stats.bones == 2 and r.stats.malformed == 0


def test_the_receiver_converts_a_frame_as_the_one_message_helpers_do() -> None:
    rng = np.random.default_rng(11)
    with VmcReceiver("127.0.0.1", 0) as r:
        names = ["Hips", "Spine", "LeftUpperArm", "RightLowerLeg"]
        values = {n: rng.normal(size=7) for n in names}
        root = rng.normal(size=7)
        r.handle_datagram(osc("/VMC/Ext/Root/Pos", "root", *root.tolist()))
        for n in names:
            r.handle_datagram(osc("/VMC/Ext/Bone/Pos", n, *values[n].tolist()))
        r.handle_datagram(osc("/VMC/Ext/T", 0.0))
        pose = r.latest_pose()
    assert pose is not None
    f32 = {n: v.astype(np.float32).astype(float) for n, v in values.items()}
    for n in names[1:]:
        bone = n[0].lower() + n[1:]
        np.testing.assert_allclose(
            pose.rotation(bone), unity_to_pliant_quat(f32[n][3:]), atol=1e-12
        )
    root32 = root.astype(np.float32).astype(float)
    root_rot = unity_to_pliant_quat(root32[3:])
    hips = f32["Hips"]
    want = unity_to_pliant_position(root32[:3]) + quat_rotate(
        root_rot, unity_to_pliant_position(hips[:3])
    )
    np.testing.assert_allclose(pose.root_position, want, atol=1e-12)
