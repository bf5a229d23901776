"""The compiled room: each avatar attached whole at its place, and the state map of a swap."""

from __future__ import annotations

import gc
import math
import weakref

import mujoco
import numpy as np
import pytest

from pliant.client.driver import MethodDriver
from pliant.client.situations import SITUATIONS
from pliant.server.command import Command
from pliant.server.simulation import MainSimulation
from pliant.shared.avatar import TIMESTEP, AvatarModel
from pliant.shared.config import Method
from pliant.shared.errors import ConfigError
from pliant.shared.room.model import (
    AVATAR_CONTACT_MARGIN,
    AvatarEntry,
    Placement,
    compile_room,
    method_gains,
    room_xml,
)
from pliant.shared.room.scene import Prop, Scene
from pliant.shared.rotations import quat_from_axis_angle

CUBE = Scene("cube", (Prop("cube", "box", (0.1, 0.1, 0.1), (3.0, 0.0, 0.1), vel=(0.2, 0, 0)),))


def test_each_avatar_is_the_avatar_model_attached_whole_at_its_place(
    avatar: AvatarModel,
) -> None:
    places = {1: Placement(0.0, 0.0, 0.0), 7: Placement(1.5, -2.0, 0.7)}
    room = compile_room(
        CUBE, [AvatarEntry(pid, avatar, Method.PLIANT, p) for pid, p in places.items()]
    )
    alone, alone_data = avatar.compile()
    mujoco.mj_kinematics(alone, alone_data)
    data = mujoco.MjData(room.model)
    mujoco.mj_kinematics(room.model, data)
    for pid, place in places.items():
        idx = room.avatars[pid]
        assert room.model.body(f"p{pid}/hips").id == idx.bodies.start
        # the same bodies, masses and joint ranges as the avatar on its own
        np.testing.assert_array_equal(room.model.body_mass[idx.bodies], alone.body_mass[1:])
        j0 = room.model.joint(f"p{pid}/{avatar.joint_names[0]}").id
        np.testing.assert_array_equal(
            room.model.jnt_range[j0 : j0 + avatar.nv], alone.jnt_range[: avatar.nv]
        )
        # at rest, each body sits where the avatar's own would, moved to the place
        rot = np.empty(9)
        mujoco.mju_quat2Mat(rot, quat_from_axis_angle((0, 0, 1), place.yaw))
        want = alone_data.xpos[1:] @ rot.reshape(3, 3).T + [place.x, place.y, 0.0]
        np.testing.assert_allclose(data.xpos[idx.bodies], want, atol=1e-12)
        assert set(room.geom_player[idx.geoms]) == {pid}


def test_the_servos_get_the_gains_of_each_avatars_method(avatar: AvatarModel) -> None:
    entries = [AvatarEntry(1, avatar, Method.PLIANT), AvatarEntry(2, avatar, Method.PD_STRONG)]
    entries.append(AvatarEntry(3, avatar, Method.ONEWAY, Placement(2.0, 0.0)))
    room = compile_room(Scene(), entries)
    for e in entries:
        idx = room.avatars[e.player_id]
        kp, kv = method_gains(avatar, e.method)
        np.testing.assert_array_equal(room.model.actuator_gainprm[idx.act, 0], kp)
        np.testing.assert_array_equal(room.model.actuator_biasprm[idx.act, 2], -kv)
    strong, pliant = room.avatars[2].kp, room.avatars[1].kp
    assert np.all(strong >= pliant) and np.all(strong[6:12] > pliant[6:12])
    assert not room.avatars[3].kp.any()
    with pytest.raises(ValueError):  # cached and shared between rooms: read-only
        pliant[0] = 1.0


def test_one_asset_per_distinct_avatar(avatar: AvatarModel) -> None:
    xml, assets = room_xml(
        Scene(), [AvatarEntry(k, avatar, placement=Placement(k, 0)) for k in (1, 2, 3)]
    )
    assert list(assets) == [f"avatar-{avatar.hash[:16]}.xml"]
    assert assets[f"avatar-{avatar.hash[:16]}.xml"] == avatar.mjcf.encode()
    assert xml.count("<attach ") == 3


@pytest.mark.parametrize("bad", [math.nan, math.inf])
def test_a_placement_that_is_not_a_number_is_refused(avatar: AvatarModel, bad: float) -> None:
    with pytest.raises(ConfigError, match="non-finite"):
        compile_room(Scene(), [AvatarEntry(1, avatar, placement=Placement(bad, 0.0))])


def _moving_room(avatar: AvatarModel) -> MainSimulation:
    sim = MainSimulation(CUBE)
    for pid in (1, 2, 3):
        sim.add_avatar(AvatarEntry(pid, avatar, Method.PLIANT, Placement(-1.5 * pid, 0.0)))
    target = np.zeros(avatar.nv)
    target[avatar.joint_names.index("rightUpperArm_rz")] = 1.2
    for pid in (1, 2, 3):
        sim.set_command(pid, Command.check(avatar, target))
    for _ in range(30):
        sim.step()
    return sim


def _state(sim: MainSimulation) -> dict[object, tuple[np.ndarray, np.ndarray]]:
    out: dict[object, tuple[np.ndarray, np.ndarray]] = {
        pid: (sim.qpos(pid), sim.qvel(pid)) for pid in sim.room.avatars
    }
    out["cube"] = sim.prop_state("cube")
    return out


def test_a_leave_from_the_middle_keeps_everyone_elses_state_exactly(avatar: AvatarModel) -> None:
    sim = _moving_room(avatar)
    before = _state(sim)
    warm = sim.data.qacc_warmstart[sim.room.avatars[3].dofs].copy()
    sim.swap(sim.plan(remove=[2]))
    after = _state(sim)
    assert set(after) == {1, 3, "cube"}
    for key in after:
        np.testing.assert_array_equal(after[key][0], before[key][0])
        np.testing.assert_array_equal(after[key][1], before[key][1])
    np.testing.assert_array_equal(sim.data.qacc_warmstart[sim.room.avatars[3].dofs], warm)
    assert np.abs(before[3][1]).max() > 1e-3  # they were moving


def test_a_plan_made_against_an_older_room_still_carries_the_state(avatar: AvatarModel) -> None:
    sim = _moving_room(avatar)
    stale = sim.plan(remove=[1])  # planned now ...
    sim.swap(sim.plan(add=[AvatarEntry(4, avatar, placement=Placement(4.0, 0.0))]))
    for _ in range(5):
        sim.step()
    before = _state(sim)
    sim.swap(stale)  # ... swapped in after another change: its map is rebuilt
    after = _state(sim)
    assert set(after) == {2, 3, "cube"}
    for key in after:
        np.testing.assert_array_equal(after[key][0], before[key][0])
        np.testing.assert_array_equal(after[key][1], before[key][1])


def test_a_swapped_out_room_is_freed_once_its_holder_drops_it(avatar: AvatarModel) -> None:
    sim = _moving_room(avatar)
    gone = []
    for k in range(3):  # rooms must not keep the rooms they were planned against alive
        old = sim.swap(sim.plan(add=[AvatarEntry(10 + k, avatar, placement=Placement(0, 3 + k))]))
        gone.append(weakref.ref(old[0]))
        del old
    gc.collect()
    assert [r() for r in gone] == [None, None, None]


def _ball_penetration(avatar: AvatarModel, margin: float | None) -> float:
    """A 1 kg ball thrown at 5 m/s at a standing avatar's chest: deepest penetration [m]."""
    ball = Prop("ball", "sphere", (0.06,), (0.7, 0.0, 1.25), mass=1.0, vel=(-5.0, 0.0, 0.0))
    sim = MainSimulation(Scene("ball", (ball,)))
    sim.add_avatar(AvatarEntry(1, avatar, Method.PD_STRONG))
    m = sim.model
    if margin is not None:  # the room as it would be with another avatar margin
        mine = sim.room.avatars[1].geoms
        m.geom_margin[mine] = np.where(m.geom_margin[mine] > 0, margin, m.geom_margin[mine])
    ball_geom = m.geom("prop/ball").id
    hold = Command.check(avatar, avatar.rest_qpos())
    deepest, touched = 0.0, False
    for _ in range(150):
        sim.set_command(1, hold)
        sim.step()
        d = sim.data
        for c in d.contact[: d.ncon]:
            if ball_geom in (c.geom1, c.geom2) and m.geom(c.geom1).name != "floor":
                touched = True
                deepest = max(deepest, -float(c.dist))
    assert touched, "the ball missed the avatar"
    return deepest


def test_a_fast_ball_is_stopped_within_3_mm_of_an_avatars_surface(avatar: AvatarModel) -> None:
    assert AVATAR_CONTACT_MARGIN > 0
    assert _ball_penetration(avatar, None) <= 0.003
    # without the margin the same throw sinks in further (what the margin is for)
    assert _ball_penetration(avatar, 0.0) > 0.003


def test_avatar_colliders_get_the_contact_margin_and_the_feet_keep_theirs(
    avatar: AvatarModel,
) -> None:
    room = compile_room(CUBE, [AvatarEntry(1, avatar, Method.PLIANT)])
    m = room.model
    alone, _ = avatar.compile()
    for g in np.flatnonzero(room.geom_player == 1):
        own = alone.geom_margin[alone.geom(m.geom(g).name.removeprefix("p1/")).id]
        assert m.geom_margin[g] == (own if own != 0 else AVATAR_CONTACT_MARGIN)
    assert m.geom_margin[m.geom("prop/cube").id] == 0.0


def test_the_margin_leaves_a_standing_avatar_clear_of_its_own_body(avatar: AvatarModel) -> None:
    """Self-pairs get twice the margin; the tracking simulation, blind to its own body,
    would not feel a self-contact that the margin switched on in the default stance."""
    room = compile_room(Scene(), [AvatarEntry(1, avatar, Method.PLIANT)])
    m, d = room.model, mujoco.MjData(room.model)
    stance = SITUATIONS["hug"](avatar).other_motion
    driver = MethodDriver(avatar, Method.PLIANT, stance, TIMESTEP)
    d.qpos[room.avatars[1].qpos] = driver.initial_qpos
    mujoco.mj_forward(m, d)
    own = [
        (m.geom(c.geom1).name, m.geom(c.geom2).name, c.dist)
        for c in d.contact[: d.ncon]
        if room.geom_player[c.geom1] == room.geom_player[c.geom2] == 1
    ]
    assert own == []
