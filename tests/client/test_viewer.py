"""The viewer's local copy of the room, and the keyboard fallback for k_stiff."""

from __future__ import annotations

import io

import mujoco
import numpy as np

from pliant.client.input.stiffness import KeyboardStiffness
from pliant.client.keys import read_keys
from pliant.client.viewer import RoomView
from pliant.server.simulation import MainSimulation
from pliant.server.snapshot import build_snapshot
from pliant.shared.avatar import AvatarModel
from pliant.shared.room.model import AvatarEntry, Placement
from pliant.shared.room.scene import Scene


def test_the_view_poses_every_avatar_where_the_snapshot_says(avatar: AvatarModel) -> None:
    sim = MainSimulation(Scene())
    sim.add_avatar(AvatarEntry(1, avatar))
    sim.add_avatar(AvatarEntry(2, avatar, placement=Placement(1.5, -0.5, 2.5)))
    rng = np.random.default_rng(3)
    for pid in (1, 2):
        q = avatar.clamp(rng.uniform(-0.7, 0.7, avatar.nv))
        q[:3] = rng.uniform(-0.2, 0.2, 3)
        sim.reset_avatar(pid, q)
    mujoco.mj_kinematics(sim.model, sim.data)
    snap = build_snapshot(sim, [], [])
    view = RoomView(avatar)
    assert view.show(snap)  # first snapshot: built
    assert not view.show(snap)  # same players: posed only
    assert view.room is not None and view.data is not None
    for pid in (1, 2):
        shown = view.data.xpos[view.room.avatars[pid].bodies]
        np.testing.assert_allclose(shown, sim.body_poses(pid)[0], atol=1e-9)


def test_typed_digits_set_k_stiff() -> None:
    keys = KeyboardStiffness()
    read_keys(keys, io.StringIO("3\nx7\n")).join(timeout=5)
    assert keys.k_stiff() == 7.0
