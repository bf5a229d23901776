"""Avatar slots' rows: which fields a slot write copies, and which avatars fit a slot."""

from __future__ import annotations

import numpy as np

from pliant.shared.avatar import TIMESTEP, AvatarDescription, AvatarModel, build_avatar
from pliant.shared.config import Method
from pliant.shared.room.model import AvatarEntry, Placement, compile_room
from pliant.shared.room.scene import Scene
from pliant.shared.room.slots import SLOT_ID0, float_fields, park_place, same_topology
from pliant.shared.skeleton import Bone, Skeleton, default_skeleton


def test_a_slot_write_copies_sizes_masses_gains_and_derived_constants_not_indices(
    avatar: AvatarModel,
) -> None:
    room = compile_room(Scene("t"), [AvatarEntry(1, avatar)], TIMESTEP)
    names = {name for _, name in float_fields(room.model)}
    for f in (
        "body_mass",
        "body_inertia",
        "body_pos",
        "geom_size",
        "jnt_range",
        "actuator_gainprm",
        "actuator_biasprm",
        "dof_invweight0",
        "body_subtreemass",
    ):
        assert f in names
    for f in ("body_parentid", "jnt_qposadr", "geom_bodyid", "actuator_trnid", "geom_contype"):
        assert f not in names  # indices and ints stay: the topology is the same


def test_an_avatar_fits_a_slot_when_its_bones_do(avatar: AvatarModel) -> None:
    x, y = park_place(0)
    slot = AvatarEntry(SLOT_ID0, avatar, Method.PLIANT, Placement(x, y))
    room = compile_room(Scene("t"), [], TIMESTEP, empty=[slot])
    assert not room.avatars and list(room.slots) == [SLOT_ID0]
    a = room.slots[SLOT_ID0].rows(room.model)
    assert not room.model.geom_contype[a.geoms].any()
    np.testing.assert_array_equal(room.data.qpos[a.qpos], avatar.rest_qpos())  # starts at rest

    def fits(av: AvatarModel) -> bool:
        lone = compile_room(Scene("t"), [AvatarEntry(5, av)], TIMESTEP)
        return same_topology(room.model, a, lone.model, lone.avatars[5].rows(lone.model))

    assert fits(build_avatar(AvatarDescription(total_mass=80.0)))
    bones = tuple(
        Bone(b.name, "chest" if b.parent == "upperChest" else b.parent, b.offset, b.tail)
        for b in default_skeleton().bones
        if b.name != "upperChest"
    )
    assert not fits(build_avatar(AvatarDescription(Skeleton(bones, 1.6))))
