"""The BVH export of a recorded avatar: read back by the project's own BVH reader, it gives
every body's rotation within 0.1 deg and the hips' position, in the standard layout."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from pliant.client.export_bvh import AXES, CM, bvh_text, from_bvh_axes
from pliant.client.motion.bvh import parse_bvh
from pliant.client.motion.quat_batch import qconj, qmul
from pliant.shared.avatar import AvatarModel
from pliant.shared.recording import (
    MAGIC,
    Frame,
    PlayerInfo,
    RecordingError,
    frames_chunk,
    meta_chunk,
    parse_recording,
    players_chunk,
)

FRAMES = 40


def _recording(avatar: AvatarModel, seed: int = 3) -> tuple[bytes, list[Frame]]:
    """Frames of the avatar in real MuJoCo poses: random joint angles within the limits,
    big root turns included (the gimbal-prone case)."""
    rng = np.random.default_rng(seed)
    model, data = avatar.compile()
    lo, hi = avatar.limits
    lo, hi = np.where(np.isfinite(lo), lo, -np.pi), np.where(np.isfinite(hi), hi, np.pi)
    frames = []
    nb = len(avatar.bodies)
    for k in range(FRAMES):
        data.qpos[:] = rng.uniform(lo, hi)
        data.qpos[:3] = rng.uniform(-0.5, 0.5, 3)
        mujoco.mj_kinematics(model, data)
        pos, quat = data.xpos[1 : 1 + nb].copy(), data.xquat[1 : 1 + nb].copy()
        frames.append(Frame(k * 8, k / 60.0, {7: (pos, quat)}, {}))
    info = PlayerInfo(7, "ada", avatar.description.to_dict(), (1.0, 2.0, 0.5), avatar.bodies)
    data_bytes = (
        MAGIC
        + meta_chunk("r", "empty", 0.002, 60.0, 0.0)
        + players_chunk([info])
        + frames_chunk(frames[:25])
        + frames_chunk(frames[25:])
    )
    return data_bytes, frames


def test_the_bvh_reads_back_within_a_tenth_of_a_degree(avatar: AvatarModel) -> None:
    data, frames = _recording(avatar)
    rec = parse_recording(data)
    bvh = parse_bvh(bvh_text(rec, "ada"))
    skel = avatar.description.skeleton

    assert bvh.names == skel.names
    assert bvh.n_frames == FRAMES
    assert bvh.frame_time == pytest.approx(1 / 60.0, abs=1e-6)
    assert bvh.joints[0].channels == (
        "Xposition", "Yposition", "Zposition", "Zrotation", "Xrotation", "Yrotation",
    )  # fmt: skip
    assert all(j.channels == ("Zrotation", "Xrotation", "Yrotation") for j in bvh.joints[1:])
    for j, bone in zip(bvh.joints[1:], skel.bones[1:], strict=True):
        assert bvh.names[j.parent] == bone.parent
        assert np.allclose(j.offset, AXES @ np.array(bone.offset) * CM, atol=1e-5)

    # world rotations by forward kinematics over the read-back local rotations
    local = from_bvh_axes(bvh.local_rotations())  # (F, J, 4) in Pliant's axes
    world = local.copy()
    for i, j in enumerate(bvh.joints):
        if j.parent >= 0:
            world[:, i] = qmul(world[:, j.parent], local[:, i])
    order = [avatar.bodies.index(n) for n in bvh.names]
    want = np.stack([f.bodies[7][1] for f in frames])[:, order]  # float32 on disk
    rel = qmul(qconj(want), world)
    angle = np.degrees(2 * np.arccos(np.clip(np.abs(rel[..., 0]), 0.0, 1.0)))
    assert angle.max() < 0.1, angle.max()

    hips = np.stack([f.bodies[7][0][0] for f in frames])
    assert np.allclose(bvh.root_positions() / CM, hips @ AXES.T, atol=1e-5)


def test_a_player_is_found_by_name_or_id_and_a_stranger_is_named(avatar: AvatarModel) -> None:
    rec = parse_recording(_recording(avatar)[0])
    assert rec.player("7").name == "ada"
    with pytest.raises(RecordingError, match=r"no player 'bob'.*ada \(id 7\)"):
        bvh_text(rec, "bob")
