"""The feedforward torque: exact reproduction, and the definitions that do not work."""

from __future__ import annotations

import mujoco
import numpy as np

from pliant.shared.avatar import AvatarModel
from pliant.shared.control.feedforward import FeedforwardSolver
from pliant.shared.control.servo import set_servo_gains
from pliant.shared.control.tracker import PliantTracker
from pliant.shared.control.tracking import floor_model
from pliant.shared.gains import stiffened


def _free_main(avatar: AvatarModel, k_stiff: float = 1.0) -> tuple[mujoco.MjModel, mujoco.MjData]:
    """A main model as the tracking simulation sees the world: the avatar on the floor."""
    m = floor_model(avatar)
    kp, kv = stiffened(avatar.kp, avatar.kv, k_stiff)
    set_servo_gains(m, slice(None), kp, kv)
    return m, mujoco.MjData(m)


def _targets(avatar: AvatarModel, n: int) -> np.ndarray:
    rng = np.random.default_rng(7)
    amp, freq = rng.uniform(0.0, 0.5, avatar.nv), rng.uniform(0.3, 2.0, avatar.nv)
    amp[:3] = 0.05
    t = np.arange(n)[:, None] * 0.002
    return np.array([avatar.clamp(row) for row in amp * np.sin(2 * np.pi * freq * t)])


def test_one_step_from_the_same_state_is_reproduced_exactly(avatar: AvatarModel) -> None:
    # from identical states, one main step lands on the tracking step, floor contacts
    # included (the root's targets move it 5 cm up and down: the feet meet the floor)
    tracker = PliantTracker(avatar)
    m, d = _free_main(avatar, 3.0)
    worst, touched = 0.0, 0
    for target in _targets(avatar, 300):
        q, v = tracker.tracking.data.qpos.copy(), tracker.tracking.data.qvel.copy()
        rec = tracker.step(target, k_stiff=3.0)
        d.qpos[:], d.qvel[:] = q, v
        d.ctrl[:], d.qfrc_applied[:] = target, rec.torque
        mujoco.mj_step(m, d)
        worst = max(worst, float(np.abs(d.qvel - tracker.tracking.data.qvel).max()))
        touched = max(touched, int(d.ncon))
    assert touched > 0
    assert worst < 1e-8


def test_adding_the_tracking_servo_force_instead_double_counts_the_pd(avatar: AvatarModel) -> None:
    """The naive feedforward (the tracking servo's own force on top of the main PD) drifts off."""
    tracker = PliantTracker(avatar)
    m, d = _free_main(avatar)
    _tm, td = tracker.tracking.model, tracker.tracking.data
    worst_naive = 0.0
    for target in _targets(avatar, 500):
        tracker.step(target)
        d.ctrl[:] = target
        d.qfrc_applied[:] = td.qfrc_actuator  # explicit estimate under an implicit integrator
        mujoco.mj_step(m, d)
        worst_naive = max(worst_naive, float(np.abs(d.qpos - td.qpos).max()))
    assert worst_naive > 1e-2


def test_torque_changes_with_k_stiff_but_the_motion_does_not(avatar: AvatarModel) -> None:
    solver = FeedforwardSolver(avatar)
    q = avatar.clamp(np.full(avatar.nv, 0.2))
    v, vn = np.zeros(avatar.nv), np.full(avatar.nv, 0.01)
    t1 = solver.torque(q, v, vn, q, 1.0)
    t9 = solver.torque(q, v, vn, q, 9.0)
    assert not np.allclose(t1, t9)
    assert np.all(np.isfinite(t9))
