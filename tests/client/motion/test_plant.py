"""Planted feet: each leg puts its foot on the floor, flight stays flight."""

from __future__ import annotations

import numpy as np
import pytest

from pliant.client.driver import MethodDriver
from pliant.client.motion.library import builtin_clip
from pliant.client.motion.plant import LegPlanter, ramped_drops, stance
from pliant.client.motion.pose import Clip
from pliant.client.motion.sampling import CLEARANCE, TargetStream
from pliant.client.motion.soles import FloorFit
from pliant.shared.avatar import TIMESTEP, AvatarModel
from pliant.shared.config import Method
from pliant.shared.rotations import IDENTITY

# what `pliant bench motion` calls planted: sole below 30 mm, foot slower than 0.25 m/s
BENCH_HEIGHT, BENCH_SPEED = 0.03, 0.25


def _index(avatar: AvatarModel, name: str) -> int:
    return list(avatar.joint_names).index(name)


def test_a_raised_foot_comes_down_by_its_drop_and_nothing_else_moves(
    avatar: AvatarModel,
) -> None:
    q = avatar.rest_qpos()
    q[_index(avatar, "rightUpperLeg_ry")] = -0.35  # hip flexed, knee bent: the foot is up
    q[_index(avatar, "rightLowerLeg_ry")] = 0.6
    q[_index(avatar, "rightFoot_ry")] = -0.25  # about flat
    fit = FloorFit(avatar)
    before = fit.measure(q).soles
    assert before[0] == pytest.approx(0.0, abs=1e-9) and before[1] > 0.02
    out = LegPlanter(avatar).lower(q, np.array([0.0, before[1] - 0.001]))
    after = fit.measure(out).soles
    assert after[1] == pytest.approx(0.001, abs=5e-4)  # [m] on the floor, to the tolerance
    assert after[0] == before[0]
    legs = [i for i, d in enumerate(avatar.dofs) if d.bone.startswith("rightUpperLeg")]
    legs += [i for i, d in enumerate(avatar.dofs) if d.bone in ("rightLowerLeg", "rightFoot")]
    untouched = np.setdiff1d(np.arange(avatar.nv), legs)
    np.testing.assert_array_equal(out[untouched], q[untouched])


def test_drops_ramp_around_a_stance_and_never_go_below_the_floor() -> None:
    times = np.array([-0.1, -0.05, 0.0, 0.05, 0.1])
    goal = np.zeros((5, 2))
    goal[4] = [0.02, 0.0]  # the left foot is planted 0.1 s later, 20 mm up
    d = ramped_drops(goal, times, 0.0, np.array([0.03, 0.01]))
    assert d[0] == 0.0  # 0.02 - 0.5 m/s * 0.1 s: the ramp has not reached it yet
    d = ramped_drops(goal, times, 0.08, np.array([0.03, 0.01]))
    assert d[0] == pytest.approx(0.02 - 0.5 * 0.02)
    d = ramped_drops(goal, times, 0.1, np.array([0.005, 0.01]))
    assert d[0] == 0.005  # the sole's height at most: on the floor, not into it
    assert not stance(np.array([0.02]), np.array([0.5]))[0]  # moving: not planted
    assert stance(np.array([0.02]), np.array([0.1]))[0]


def _soles(avatar: AvatarModel, qs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    fit = FloorFit(avatar)
    feet = [fit.measure(q) for q in qs]
    return np.array([f.soles for f in feet]), np.array([f.centres for f in feet])


@pytest.mark.parametrize("name", ["walk", "punch", "dance"])
def test_every_planted_foot_stands_on_the_floor(avatar: AvatarModel, name: str) -> None:
    clip = builtin_clip(name, avatar.description.skeleton, loop=False)
    stream = TargetStream(clip, avatar, TIMESTEP)
    n = round(clip.duration / TIMESTEP)
    soles, centres = _soles(avatar, np.array([stream.at_step(k)[0] for k in range(n)]))
    speed = np.linalg.norm(np.gradient(centres, TIMESTEP, axis=0), axis=2)  # (n, 2)
    planted = (soles < BENCH_HEIGHT) & (speed < BENCH_SPEED)
    assert planted.mean() > 0.1  # the clips stand
    assert soles[planted].max() < 0.005  # [m] every planted sole within 5 mm of the floor
    assert soles.min() > -0.002  # and a spline's dip stays above the feet's contact margin
    # without planting the second foot hovered: this is what the legs changed
    flat = TargetStream(clip, avatar, TIMESTEP, plant=False)
    soles0, _ = _soles(avatar, np.array([flat.at_step(k)[0] for k in range(n)]))
    assert soles0[planted].max() > 0.005


def test_a_jump_still_leaves_the_floor(avatar: AvatarModel) -> None:
    """The rest pose thrown up 0.3 m and caught: the feet follow the hips up."""
    g, h = 9.81, 0.3
    up = np.sqrt(2 * g * h)  # [m/s]
    dt = 1 / 60
    t = np.arange(0.0, 1.2, dt)
    z = np.where((t > 0.2) & (t < 0.2 + 2 * up / g), up * (t - 0.2) - 0.5 * g * (t - 0.2) ** 2, 0)
    root = np.zeros((t.size, 3))
    root[:, 2] = avatar.root_rest_position()[2] + np.maximum(z, 0.0)
    rotations = np.tile(IDENTITY, (t.size, 1, 1))
    clip = Clip(("hips",), root, rotations, dt, False)
    stream = TargetStream(clip, avatar, TIMESTEP)
    qs = np.array([stream.at_step(k)[0] for k in range(round(1.2 / TIMESTEP) - 40)])
    soles, _ = _soles(avatar, qs)
    assert soles.max() > 0.25  # [m] up in the air at the apex
    assert abs(soles[: round(0.15 / TIMESTEP)].max() - CLEARANCE) < 1e-3  # stood before


def test_a_fast_landing_never_dips_into_the_floor_between_frames(avatar: AvatarModel) -> None:
    """The run lands at 1.2 m/s down and 2 m/s forward on 30 Hz frames: the spline between
    two frames on the floor dipped a foot 4 mm into it, and the tracking simulation's
    friction held that foot 25 mm behind its target (`pliant bench motion`'s run)."""
    clip = builtin_clip("run", avatar.description.skeleton, loop=False)
    stream = TargetStream(clip, avatar, TIMESTEP)
    fit = FloorFit(avatar)
    n = round(clip.duration / TIMESTEP)
    qs = np.array([stream.at_step(k)[0] for k in range(n)])
    lowest = np.array([fit.lowest(q)[1] for q in qs])
    soles, _ = _soles(avatar, qs)
    assert (soles < 0.002).mean() > 0.2  # the run's feet do meet the floor
    assert lowest.min() > -1e-6  # [m] and no collider of a target ever goes into it


def _leg_accelerations(avatar: AvatarModel, clip: Clip, plant: bool) -> np.ndarray:
    """(n - 2, k) second differences [rad/s^2] of the legs' hinge targets over a clip."""
    stream = TargetStream(clip, avatar, TIMESTEP, plant=plant)
    n = round(clip.duration / TIMESTEP)
    qs = np.array([stream.at_step(k)[0] for k in range(n)])
    legs = [
        i
        for i, d in enumerate(avatar.dofs)
        if d.kind == "hinge" and d.bone.endswith(("UpperLeg", "LowerLeg", "Foot"))
    ]
    out: np.ndarray = np.diff(qs[:, legs], 2, axis=0) / TIMESTEP**2
    return out


@pytest.mark.parametrize("name", ["walk", "dance"])
def test_planting_adds_little_acceleration_to_the_legs(avatar: AvatarModel, name: str) -> None:
    """What planting changes per frame is not smooth (a straight leg needs 0.15 rad of
    knee for a hovering foot's 9 mm); through a spline that passes through every frame
    it doubled the walk's leg accelerations (RMS 80 rad/s^2 against the performer's 40,
    at most 880 against 390), and the tracking servos' lags made the planted feet
    ring (below). Smoothed over the frames, it adds a fifth at most."""
    clip = builtin_clip(name, avatar.description.skeleton, loop=False)
    planted = _leg_accelerations(avatar, clip, plant=True)
    flat = _leg_accelerations(avatar, clip, plant=False)
    assert np.sqrt(np.mean(planted**2)) < 1.3 * np.sqrt(np.mean(flat**2))


def test_a_planted_foot_of_the_tracking_simulation_does_not_ring(avatar: AvatarModel) -> None:
    """The client's own loop over the walk (`MethodDriver`: the wire's rounding, PLIANT's
    x1000 tracking simulation on the floor): a planted foot slides no more than its target
    (the targets before the rounding) does, plus `pliant bench motion`'s allowance of
    20 mm/s. It rang about its target by up to 1.6 mm at the frame rate, in the air: 66
    mm/s against the target's 31."""
    clip = builtin_clip("walk", avatar.description.skeleton, loop=False)
    driver = MethodDriver(avatar, Method.PLIANT, clip, TIMESTEP)
    stream = TargetStream(clip, avatar, TIMESTEP)
    n = round(clip.duration / TIMESTEP)
    targets, tracked = [], []
    for k in range(n):
        driver.next()
        q = driver.tracking_qpos
        assert q is not None
        tracked.append(q)
        targets.append(stream.at_step(k)[0])
    soles, feet = _soles(avatar, np.array(targets))
    _, tracked_feet = _soles(avatar, np.array(tracked))
    speed = np.linalg.norm(np.gradient(feet, TIMESTEP, axis=0), axis=2)  # (n, 2)
    planted = (soles < BENCH_HEIGHT) & (speed < BENCH_SPEED)
    assert planted.mean() > 0.3

    def slip(x: np.ndarray) -> float:  # [m/s] mean horizontal speed of the planted feet
        v = np.linalg.norm(np.gradient(x[:, :, :2], TIMESTEP, axis=0), axis=2)
        return float(v[planted].mean())

    assert slip(tracked_feet) <= slip(feet) + 0.020
