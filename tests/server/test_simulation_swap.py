"""Swapping a recompiled room in: what `plan` prepares off the tick thread changes nothing
but what the tick thread pays (server/simulation.py `plan`, `_prepare`, `swap`)."""

from __future__ import annotations

import resource
import sys
from dataclasses import replace

import mujoco
import numpy as np
import pytest

from pliant.server.command import Command
from pliant.server.simulation import MainSimulation
from pliant.shared.avatar import AvatarModel
from pliant.shared.config import Method
from pliant.shared.room.model import AvatarEntry, Placement
from pliant.shared.room.scene import Prop, Scene

SCENE = Scene(
    "cube", (Prop("cube", "box", (0.1, 0.1, 0.1), (1.5, 0.0, 0.1), mass=2.0, vel=(0.3, 0, 0)),)
)
#: the state a swap carries or a fresh MjData starts with
STATE = ("qpos", "qvel", "qacc_warmstart", "qfrc_applied", "ctrl", "act", "xfrc_applied")


def _reach(avatar: AvatarModel, k: float) -> Command:
    target = avatar.rest_qpos()
    target[avatar.joint_names.index("rightUpperArm_rz")] = 1.2
    return Command.check(avatar, target, k_stiff=k)


def _moving_pair(avatar: AvatarModel) -> MainSimulation:
    """Two avatars facing each other within reach, one reaching at k_stiff 3, 60 steps in
    (the same every time: MuJoCo is deterministic)."""
    sim = MainSimulation(SCENE)
    sim.add_avatar(AvatarEntry(1, avatar, Method.PLIANT))
    sim.add_avatar(AvatarEntry(2, avatar, Method.PD_WEAK, Placement(0.0, 0.7, np.pi)))
    for _ in range(60):
        sim.set_command(1, _reach(avatar, 3.0))
        sim.set_command(2, _reach(avatar, 1.0))
        sim.step()
    return sim


def _steps(sim: MainSimulation, avatar: AvatarModel, n: int) -> None:
    for _ in range(n):
        sim.set_command(1, _reach(avatar, 3.0))
        sim.set_command(2, _reach(avatar, 1.0))
        sim.step()


def test_a_planned_room_starts_from_a_fresh_data_and_runs_as_one(avatar: AvatarModel) -> None:
    # plan rehearses a step on the new data (to touch its memory) and resets it: no trace
    sim, twin = _moving_pair(avatar), _moving_pair(avatar)
    joiner = AvatarEntry(3, avatar, Method.PLIANT, Placement(2.0, -2.0, 0.0))
    room = sim.plan(add=[joiner])
    assert room.data is not None and room.carry is not None and room.carry.ready
    fresh = mujoco.MjData(room.model)
    for name in STATE:
        np.testing.assert_array_equal(getattr(room.data, name), getattr(fresh, name), name)
    assert room.data.time == fresh.time and room.data.ncon == 0
    assert all(w.number == 0 for w in room.data.warning)
    # the twin swaps the same plan into a data it never touched, the world marked as usual
    other = twin.plan(add=[joiner])
    sim.swap(room)
    twin.swap(replace(other, data=mujoco.MjData(other.model)))
    for s in (sim, twin):
        s.set_command(3, Command.check(avatar, avatar.rest_qpos()))
    _steps(sim, avatar, 50)
    _steps(twin, avatar, 50)
    for name in STATE:
        np.testing.assert_array_equal(getattr(sim.data, name), getattr(twin.data, name), name)
    np.testing.assert_array_equal(sim.model.geom_contype, twin.model.geom_contype)


def test_servo_gains_follow_k_stiff_across_a_swap(avatar: AvatarModel) -> None:
    # a recompiled room's servos start at k_stiff = 1; the stiffened avatar gets its 3 again
    sim = _moving_pair(avatar)
    sim.swap(sim.plan(add=[AvatarEntry(3, avatar, Method.PLIANT, Placement(2.0, -2.0, 0.0))]))
    _steps(sim, avatar, 1)
    one, two = sim.index(1), sim.index(2)
    np.testing.assert_array_equal(sim.model.actuator_gainprm[one.act, 0], 3.0 * one.kp)
    np.testing.assert_array_equal(sim.model.actuator_biasprm[one.act, 2], -3.0 * one.kv)
    np.testing.assert_array_equal(sim.model.actuator_gainprm[two.act, 0], two.kp)
    np.testing.assert_array_equal(sim.model.actuator_biasprm[two.act, 2], -two.kv)


@pytest.mark.skipif(sys.platform != "linux", reason="per-thread page faults: Linux getrusage")
def test_the_first_step_after_a_swap_faults_in_no_fresh_memory(avatar: AvatarModel) -> None:
    # the fresh data's arena was first touched by the first step on the tick thread: about
    # a hundred page faults at 12 avatars (0.4 ms more than the steps before it, with the
    # cold caches); plan touches it off the tick thread
    sim = MainSimulation(SCENE)
    place = [Placement(1.5 * (k % 4), 1.5 * (k // 4), 0.0) for k in range(13)]
    entries = [AvatarEntry(k + 1, avatar, Method.PLIANT, place[k]) for k in range(13)]
    sim.swap(sim.plan(add=entries[:12]))
    for _ in range(20):
        for e in entries[:12]:
            sim.set_command(e.player_id, _reach(avatar, 1.0))
        sim.step()
    room = sim.plan(add=entries[12:])
    before = resource.getrusage(resource.RUSAGE_THREAD).ru_minflt
    retired = sim.swap(room)
    for e in entries:
        sim.set_command(e.player_id, _reach(avatar, 1.0))
    sim.step()
    faults = resource.getrusage(resource.RUSAGE_THREAD).ru_minflt - before
    del retired
    assert faults < 20, f"{faults} page faults in the swap and the first step"
