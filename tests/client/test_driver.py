"""The client step: every value on the wire's grid, the tracking simulation run on the
performer's own (unrounded) values with the main servos' part of the torque on the grid's,
and the torque's rounding carried so that nothing is lost over time."""

from __future__ import annotations

import numpy as np

from pliant.client.driver import MethodDriver, tracking_encoding
from pliant.client.motion.sampling import TargetStream
from pliant.client.scenarios import role_motion
from pliant.client.sources import make_source
from pliant.shared.avatar import TIMESTEP, AvatarModel
from pliant.shared.config import Method, check_k_stiff
from pliant.shared.control.tracker import PliantTracker
from pliant.shared.protocol import UpstreamEncoding


def _on_grid(x: np.ndarray, bits: int | tuple[int, ...]) -> bool:
    scaled = np.asarray(x) * np.ldexp(1.0, np.asarray(bits))
    return bool(np.array_equal(scaled, np.round(scaled)))


def test_the_step_is_on_the_grid_and_its_torque_adds_up_to_the_trackers(
    avatar: AvatarModel,
) -> None:
    motion = role_motion("hug", "actor", avatar)
    drv = MethodDriver(avatar, Method.PLIANT, motion, TIMESTEP, use_target_velocity=True)
    e = drv.encoding  # a tracking client's: a step per column (`tracking_encoding`)
    assert e == tracking_encoding(avatar) and len(set(e.bits("torques"))) > 4
    half = 0.5 * np.ldexp(1.0, -np.asarray(e.bits("torques")))
    twin = PliantTracker(avatar, use_target_velocity=True)  # fed what the driver tracked on
    twin.reset(drv.initial_qpos)
    performer = TargetStream(role_motion("hug", "actor", avatar), avatar, TIMESTEP)
    lo, hi = avatar.torque_bounds
    k = check_k_stiff(2.7)
    sent, wanted = np.zeros(avatar.nv), np.zeros(avatar.nv)
    for i in range(60):
        cmd = drv.next(k)
        assert cmd.step == i and cmd.torque is not None and cmd.tracking_q is not None
        assert _on_grid(cmd.target, e.bits("targets"))
        assert _on_grid(cmd.target_velocity, e.bits("target_velocities"))
        assert _on_grid(cmd.torque, e.bits("torques"))
        assert cmd.k_stiff == round(2.7 * 256) / 256
        np.testing.assert_array_equal(cmd.tracking_q, twin.tracking.data.qpos)
        q, qd = performer.at_step(i)
        rec = twin.step(q, cmd.k_stiff, qd, main_target=cmd.target)
        sent += cmd.torque
        wanted += np.minimum(np.maximum(rec.torque, lo), hi)
        # error feedback: the sum of what is sent never strays half a step from the wanted
        assert np.all(np.abs(sent - wanted) <= half + 1e-9)


def test_a_thin_or_pd_driver_tracks_nothing(avatar: AvatarModel) -> None:
    motion = role_motion("stance", "other", avatar)
    for method, tracks in ((Method.PLIANT, False), (Method.PD_WEAK, True)):
        cmd = MethodDriver(avatar, method, motion, TIMESTEP, tracks=tracks).next()
        assert cmd.torque is None and cmd.tracking_q is None


def test_the_torque_carries_no_staircase_of_the_grid(avatar: AvatarModel) -> None:
    """The tracking simulation follows the performer's own targets, not their rounding: on
    the grid (2^-11 rad or m) a moving target steps by a grid line every few steps, the
    x1000 servos followed each step, and the root's force jumped by hundreds of newtons
    from one 2 ms step to the next (the walk: median |second difference| of the torques
    2.2 N m, p99 500; Upstream 54 kB/s, mostly torques). The torque is now as smooth as
    the motion (0.12 N m) and the main simulation follows as closely (`bench motion`).
    (On the uniform default grid: a tracking client's own coarse torque steps dither.)"""
    drv = MethodDriver(
        avatar,
        Method.PLIANT,
        make_source("clip:walk", avatar),
        TIMESTEP,
        use_target_velocity=True,
        encoding=UpstreamEncoding(),
    )
    torques = []
    for _ in range(400):
        cmd = drv.next()
        assert cmd.torque is not None
        torques.append(cmd.torque)
    d2 = np.abs(np.diff(np.asarray(torques)[50:], 2, axis=0))
    assert float(np.median(d2)) < 0.5, float(np.median(d2))


def test_a_skip_puts_the_tracking_on_the_new_step_without_a_kick(avatar: AvatarModel) -> None:
    # A client behind its clock leaves steps out (Player's max_behind_s): the next command
    # is for the later step, and its torque is what a step there costs, not the x1000
    # servos' pull across the skipped motion (which the main simulation would receive).
    def driver() -> MethodDriver:
        d = MethodDriver(avatar, Method.PLIANT, make_source("clip:punch", avatar), TIMESTEP)
        for _ in range(200):
            d.next()
        return d

    steady = driver()
    for _ in range(125):
        steady.next()
    reference = steady.next()  # step 325, reached step by step
    skipped = driver()
    skipped.skip(125)
    after = skipped.next()
    assert after.step == reference.step == 325
    assert after.torque is not None and reference.torque is not None
    jumped = driver()
    jumped.step_index += 125  # the same skip without putting the tracking there
    kicked = jumped.next()
    assert kicked.torque is not None
    off = float(np.max(np.abs(after.torque - reference.torque)))
    kick = float(np.max(np.abs(kicked.torque - reference.torque)))
    assert off < 0.2 * kick, (off, kick)
