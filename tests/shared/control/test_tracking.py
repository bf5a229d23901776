"""The tracking simulation at x1000 gains, and the feedforward's free-space fidelity."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from pliant.client.driver import MethodDriver
from pliant.client.motion.library import builtin_clip
from pliant.client.motion.sampling import TargetStream
from pliant.client.motion.scripted import Keyframe, KeyframeMotion
from pliant.server.command import Command
from pliant.server.simulation import MainSimulation
from pliant.shared.avatar import TIMESTEP, AvatarModel
from pliant.shared.config import Method
from pliant.shared.control.tracking import TrackingSimulation
from pliant.shared.room.model import AvatarEntry
from pliant.shared.room.scene import Scene


def test_tracking_simulation_is_stable_at_x1000_over_10_s_of_a_real_clip(
    avatar: AvatarModel,
) -> None:
    clip = builtin_clip("dance", avatar.description.skeleton, loop=True)
    sim = TrackingSimulation(avatar)
    stream = TargetStream(clip, avatar, TIMESTEP)
    q0, _ = stream.at(0.0)
    sim.reset(q0)
    errors = []
    for k in range(round(10.0 / TIMESTEP)):
        q, _ = stream.at_step(k)
        step = sim.step(q)
        assert np.all(np.isfinite(step.v_next)), f"diverged at step {k}"
        errors.append(np.abs(step.q_next - q))
    err = np.array(errors)
    assert np.abs(sim.data.qvel).max() < 50.0
    # high gains: the tracking simulation stays within a few degrees of the performer
    assert float(np.sqrt(np.mean(err[:, 3:] ** 2))) < np.radians(3.0)


def test_explicit_pd_at_tracking_gains_is_what_needs_the_implicit_integrator(
    avatar: AvatarModel,
) -> None:
    """The gains as explicit torques blow up; the discrete integrator's servo does not."""
    sim = TrackingSimulation(avatar)
    m, d = sim.model, sim.data
    m.actuator_gainprm[:, 0] = 0.0
    m.actuator_biasprm[:, 1:3] = 0.0
    target = avatar.clamp(np.full(avatar.nv, 0.3))
    target[:3] = 0.0
    for _ in range(500):
        d.qfrc_applied[:] = sim.kp * (target - d.qpos) - sim.kv * d.qvel
        mujoco.mj_step(m, d)
    assert (
        not np.all(np.isfinite(d.qpos))
        or np.abs(d.qvel).max() > 1e3
        or d.warning[mujoco.mjtWarning.mjWARN_BADQACC].number > 0
    )
    implicit = TrackingSimulation(avatar)
    for _ in range(500):
        implicit.step(target)
    np.testing.assert_allclose(implicit.data.qpos, target, atol=0.02)


def _fidelity(avatar: AvatarModel, motion: object, seconds: float) -> float:
    sim = MainSimulation(Scene(), TIMESTEP)
    sim.add_avatar(AvatarEntry(1, avatar, Method.PLIANT))
    sim.model.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_CONTACT)  # free space
    drv = MethodDriver(avatar, Method.PLIANT, motion, TIMESTEP)  # type: ignore[arg-type]
    assert drv.tracker is not None
    for model in (drv.tracker.tracking.model, drv.tracker.solver.model):  # free space too
        model.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_CONTACT)
    sim.reset_avatar(1, drv.initial_qpos)
    sq, n = 0.0, 0
    for _ in range(round(seconds / TIMESTEP)):
        tracking = drv.tracking_qpos
        cmd = drv.next()
        assert tracking is not None
        diff = sim.qpos(1) - tracking
        sq += float(diff @ diff)
        n += diff.size
        sim.set_command(1, Command.check(avatar, cmd.target, cmd.torque, cmd.k_stiff))
        sim.step()
    return float(np.sqrt(sq / n))


@pytest.mark.slow
def test_main_simulation_follows_the_tracking_simulation_over_the_punch_clip(
    avatar: AvatarModel,
) -> None:
    clip = builtin_clip("punch", avatar.description.skeleton)
    assert _fidelity(avatar, clip, clip.duration + 0.5) < 1e-3


@pytest.mark.slow
def test_main_simulation_follows_the_tracking_simulation_over_a_20_s_hold(
    avatar: AvatarModel,
) -> None:
    # arms forward and the torso bent: gravity pulls harder than the low gains hold
    hold = KeyframeMotion(
        (
            Keyframe(0.0, {}),
            Keyframe(
                1.0,
                {
                    "spine": [0, 20, 0],
                    "chest": [0, 15, 0],
                    "leftUpperArm": [0, 0, -80],
                    "rightUpperArm": [0, 0, 80],
                    "neck": [0, 20, 0],
                },
            ),
            Keyframe(
                20.0,
                {
                    "spine": [0, 20, 0],
                    "chest": [0, 15, 0],
                    "leftUpperArm": [0, 0, -80],
                    "rightUpperArm": [0, 0, 80],
                    "neck": [0, 20, 0],
                },
            ),
        )
    )
    assert _fidelity(avatar, hold, 20.0) < 1e-3
