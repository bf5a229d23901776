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


def test_the_view_plays_an_avatar_between_the_snapshots_that_carried_it(
    avatar: AvatarModel,
) -> None:
    """Player 2 is in every other snapshot: the view neither rebuilds its model for the
    snapshots without it nor holds it, but poses it between its two samples."""
    from pliant.client.playback import Playback
    from pliant.shared.protocol import AvatarBodies, PlayerId, Snapshot

    sim = MainSimulation(Scene())
    sim.add_avatar(AvatarEntry(1, avatar))
    sim.add_avatar(AvatarEntry(2, avatar, placement=Placement(1.5, -0.5, 2.5)))
    mujoco.mj_kinematics(sim.model, sim.data)
    rest = {pid: sim.body_poses(pid) for pid in (1, 2)}
    play, view = Playback(), RoomView(avatar)
    for i in range(4):
        shift = np.array([0.01 * i, 0.0, 0.0])
        bodies = [AvatarBodies(PlayerId(1), rest[1][0] + shift, rest[1][1])]
        if i % 2 == 0:
            bodies.append(AvatarBodies(PlayerId(2), rest[2][0] + shift, rest[2][1]))
        play.push(Snapshot(10 * i, i / 60, bodies, full=i == 0))
        assert view.pose(play.sample(i / 60)) == (i == 0)  # built once
    view.pose(play.sample(1 / 60))  # between 2's samples at 0 and 2/60
    assert view.room is not None and view.data is not None
    shown = view.data.xpos[view.room.avatars[2].bodies]
    np.testing.assert_allclose(shown, rest[2][0] + [0.01, 0.0, 0.0], atol=1e-6)
