"""A main simulation with avatar slots: joins and leaves written in place, not recompiled."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from pliant.server.command import Command
from pliant.server.simulation import MainSimulation
from pliant.shared.avatar import TIMESTEP, AvatarDescription, AvatarModel, build_avatar
from pliant.shared.config import Method
from pliant.shared.room.model import AvatarEntry, Placement
from pliant.shared.room.scene import Scene
from pliant.shared.skeleton import Bone, Skeleton, default_skeleton


def _entry(pid: int, avatar: AvatarModel, x: float = 0.0) -> AvatarEntry:
    return AvatarEntry(pid, avatar, Method.PLIANT, Placement(x, 0.0, 0.3))


def _asleep(sim: MainSimulation) -> int:
    return int(sim.model.ntree - sim.data.ntree_awake)


def _reach(sim: MainSimulation, pid: int, avatar: AvatarModel, steps: int) -> np.ndarray:
    """Raise the right arm for `steps` steps; -> the avatar's qpos."""
    target = avatar.rest_qpos()
    target[avatar.joint_names.index("rightUpperArm_rz")] = 1.2
    cmd = Command.check(avatar, target)
    for _ in range(steps):
        sim.set_command(pid, cmd)
        sim.step()
    return sim.qpos(pid)


@pytest.fixture(scope="module")
def default_avatar() -> AvatarModel:
    return build_avatar()


def test_empty_slots_sleep_and_collide_with_nothing(default_avatar: AvatarModel) -> None:
    sim = MainSimulation(Scene("slots"), TIMESTEP, slots=3, slot_avatar=default_avatar)
    assert len(sim.room.slots) == 3 and not sim.room.avatars
    sim.step(5)
    assert _asleep(sim) == 3
    slot = next(iter(sim.room.slots.values()))
    assert not sim.model.geom_contype[slot.geoms].any()
    assert (sim.room.geom_player == -1).all()  # nobody's geoms: snapshots list no slot


def test_a_join_writes_the_avatar_into_a_slot_as_a_recompile_would_build_it(
    default_avatar: AvatarModel,
) -> None:
    """Same model object (nothing compiled but the joiner), and the joiner moves exactly
    as it does in a room recompiled without slots."""
    joiner = build_avatar(AvatarDescription(total_mass=61.0))  # other sizes, same bones
    sim = MainSimulation(Scene("slots"), TIMESTEP, slots=2, slot_avatar=default_avatar)
    model = sim.model
    planned = sim.plan(add=[_entry(7, joiner, 1.0)])
    assert planned.change is not None and planned.model is model
    sim.swap(planned)
    assert sim.model is model and 7 in sim.room.avatars and len(sim.room.slots) == 1
    assert _asleep(sim) == 1  # the other slot sleeps on
    idx = sim.room.avatars[7]
    assert sim.model.body_mass[idx.bodies].sum() == pytest.approx(61.0)
    assert (sim.room.geom_player[idx.geoms] == 7).all()

    ref = MainSimulation(Scene("slots"), TIMESTEP)
    ref.add_avatar(_entry(7, joiner, 1.0))
    np.testing.assert_allclose(
        sim.body_poses(7)[0], ref.body_poses(7)[0], atol=1e-12
    )  # placed where a recompile places it
    got, want = _reach(sim, 7, joiner, 150), _reach(ref, 7, joiner, 150)
    np.testing.assert_allclose(got, want, atol=1e-9)
    assert abs(got[joiner.joint_names.index("rightUpperArm_rz")]) > 0.5  # it did move


def test_a_leave_parks_the_slot_again_and_a_later_join_takes_it(
    default_avatar: AvatarModel,
) -> None:
    sim = MainSimulation(Scene("slots"), TIMESTEP, slots=2, slot_avatar=default_avatar)
    model = sim.model
    sim.swap(sim.plan(add=[_entry(1, default_avatar)]))
    sim.swap(sim.plan(add=[_entry(2, default_avatar, 1.5)]))
    assert not sim.room.slots
    _reach(sim, 1, default_avatar, 20)
    sim.swap(sim.plan(remove=[1]))
    assert sim.model is model and list(sim.room.avatars) == [2] and len(sim.room.slots) == 1
    slot = next(iter(sim.room.slots.values()))
    assert not sim.model.geom_contype[slot.geoms].any()
    sim.step(mujoco.mjMINAWAKE + 5)
    assert _asleep(sim) == 1  # back asleep, at rest
    sim.swap(sim.plan(add=[_entry(3, default_avatar)]))
    assert sim.model is model and set(sim.room.avatars) == {2, 3}


def test_joins_past_the_slots_and_other_topologies_recompile(
    default_avatar: AvatarModel,
) -> None:
    bones = tuple(
        Bone(b.name, "chest" if b.parent == "upperChest" else b.parent, b.offset, b.tail)
        for b in default_skeleton().bones
        if b.name != "upperChest"
    )
    other = build_avatar(AvatarDescription(Skeleton(bones, 1.6)))
    sim = MainSimulation(Scene("slots"), TIMESTEP, slots=2, slot_avatar=default_avatar)
    model = sim.model
    planned = sim.plan(add=[_entry(1, other)])
    assert planned.change is None and planned.model is not model  # recompiled
    sim.swap(planned)
    assert set(sim.room.avatars) == {1} and len(sim.room.slots) == 1  # capacity kept
    sim.swap(sim.plan(add=[_entry(2, default_avatar, 1.5)]))  # the last slot
    full = sim.model
    sim.swap(sim.plan(add=[_entry(3, default_avatar, 3.0)]))  # past the slots
    assert sim.model is not full and set(sim.room.avatars) == {1, 2, 3}
    sim.step(5)
    assert all(np.isfinite(sim.qpos(p)).all() for p in (1, 2, 3))
    sim.swap(sim.plan(remove=[1]))  # its bones are not a slot's: a recompile
    assert set(sim.room.avatars) == {2, 3}
    assert not sim.room.slots  # 3 avatars in a room of 2 slots: no empty one
    sim.swap(sim.plan(remove=[3]))  # grown past its slots: recompiled, with its slots again
    assert set(sim.room.avatars) == {2} and len(sim.room.slots) == 1
    sim.step(mujoco.mjMINAWAKE + 5)
    assert _asleep(sim) == 1


def test_a_slot_change_planned_against_another_room_is_refused(
    default_avatar: AvatarModel,
) -> None:
    sim = MainSimulation(Scene("slots"), TIMESTEP, slots=2, slot_avatar=default_avatar)
    first = sim.plan(add=[_entry(1, default_avatar)])
    sim.swap(sim.plan(add=[_entry(2, default_avatar, 1.5)]))
    with pytest.raises(Exception, match="another room"):
        sim.swap(first)
    assert set(sim.room.avatars) == {2}
