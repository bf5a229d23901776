"""Joint targets that cannot flip: a hinge past its range stops at the limit it crossed."""

from __future__ import annotations

import mujoco
import numpy as np

from pliant.client.motion.library import builtin_clip
from pliant.client.motion.sampling import TargetStream
from pliant.shared.avatar import TIMESTEP, AvatarModel
from pliant.shared.rotations import EulerBatch, quat_from_axis_angle

LO, HI = np.radians(-110.0), np.radians(100.0)

# one hinge, the range of the right upper arm's, a position servo at tracking-like gains
HINGE = f"""
<mujoco>
  <option timestep="{TIMESTEP}" integrator="discrete"/>
  <worldbody>
    <body>
      <joint name="j" type="hinge" axis="0 0 1" range="{LO} {HI}"/>
      <geom type="capsule" fromto="0 0 0 0.3 0 0" size="0.04" mass="2"/>
    </body>
  </worldbody>
  <actuator><position joint="j" kp="3000" kv="60"/></actuator>
</mujoco>
"""


def _rotations(deg: np.ndarray) -> np.ndarray:
    return np.array([quat_from_axis_angle((0.0, 0.0, 1.0), float(a)) for a in np.radians(deg)])


def _targets(quats: np.ndarray, follow: bool) -> np.ndarray:
    """The hinge's targets for a rotation sequence: followed (unwrapped) or frame by frame."""
    euler = EulerBatch(["z"])
    lo, hi = np.array([LO]), np.array([HI])
    out, near = [], None
    for q in quats:
        a = euler(q[None])
        if near is None or not follow:
            a = euler.least_violation(a, lo, hi)
        else:
            a = euler.closest(a, near, np.ones(1, dtype=bool))
        near = a
        out.append(float(np.clip(a[0], LO, HI)))
    return np.array(out)


def test_a_target_crossing_the_wrap_outside_the_range_stays_at_the_limit_it_crossed() -> None:
    # the performer turns the arm from -100 deg through -180 (the wrap) to -250 deg and back
    deg = np.concatenate([np.linspace(-100, -250, 400), np.linspace(-250, -100, 400)])
    quats = _rotations(deg)
    targets = _targets(quats, follow=True)
    step = np.radians(np.abs(np.diff(deg)).max())
    assert np.abs(np.diff(targets)).max() <= step + 1e-9  # never faster than the input
    beyond = deg < np.degrees(LO)
    np.testing.assert_allclose(targets[beyond], LO)  # held at the lower limit, not the upper
    np.testing.assert_allclose(targets[~beyond], np.radians(deg[~beyond]), atol=1e-9)
    # frame by frame (no memory) the same input flips to the upper limit: what the
    # unwrapping prevents
    naive = _targets(quats, follow=False)
    assert np.abs(np.diff(naive)).max() > np.radians(150)

    # the servo of a real hinge follows the targets without a whip (after it caught up
    # with the moving input: 50 steps); the flipping targets whip it
    input_speed = step / TIMESTEP  # [rad/s]
    assert _peak_speed(targets) < 1.5 * input_speed
    assert _peak_speed(naive) > 10 * input_speed


def _peak_speed(targets: np.ndarray) -> float:
    model = mujoco.MjModel.from_xml_string(HINGE)
    data = mujoco.MjData(model)
    data.qpos[0] = targets[0]
    speeds = []
    for t in targets:
        data.ctrl[0] = t
        mujoco.mj_step(model, data)
        speeds.append(abs(float(data.qvel[0])))
    return max(speeds[50:])


def test_the_bundled_dance_has_no_target_jump(avatar: AvatarModel) -> None:
    """Its right upper arm went -110 -> +100 deg in one step at 1.424 s before."""
    clip = builtin_clip("dance", avatar.description.skeleton, loop=False)
    stream = TargetStream(clip, avatar, TIMESTEP)
    qs = np.array(
        [stream.at_step(k)[0] for k in range(round(1.3 / TIMESTEP), round(1.6 / TIMESTEP))]
    )
    assert np.abs(np.diff(qs[:, 3:], axis=0)).max() < 0.1  # [rad per 2 ms step]
    lo, hi = avatar.limits
    assert np.all(qs >= lo - 1e-12) and np.all(qs <= hi + 1e-12)
