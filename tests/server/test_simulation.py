"""The main simulation: the four methods on a tiny scene, joins that disturb nobody, resets."""

from __future__ import annotations

import numpy as np
import pytest

from pliant.client.driver import MethodDriver
from pliant.client.motion.scripted import Keyframe, KeyframeMotion
from pliant.server.command import Command
from pliant.server.simulation import MainSimulation
from pliant.shared.avatar import TIMESTEP, AvatarModel
from pliant.shared.config import Method, check_k_stiff
from pliant.shared.errors import ConfigError
from pliant.shared.protocol import Record
from pliant.shared.room.model import AvatarEntry, Placement
from pliant.shared.room.scene import Prop, Scene

# The right arm swings forward through a fixed post standing where the hand passes.
SWING = KeyframeMotion(
    (
        Keyframe(0.0, {"rightUpperArm": [0, 0, 0]}),
        Keyframe(0.3, {"rightUpperArm": [0, 0, 0]}),
        Keyframe(0.6, {"rightUpperArm": [0, 0, 90]}),
        Keyframe(2.5, {"rightUpperArm": [0, 0, 90]}),
    )
)
POST = Prop("post", "box", (0.03, 0.03, 0.5), (0.45, -0.62, 1.0), free=False)


def swing(
    avatar: AvatarModel, method: Method, post: bool = True
) -> tuple[np.ndarray, float, MainSimulation]:
    """Shoulder angle per step, and the deepest hand-post penetration [m]."""
    sim = MainSimulation(Scene("post", (POST,) if post else ()), TIMESTEP)
    sim.add_avatar(AvatarEntry(1, avatar, method))
    drv = MethodDriver(avatar, method, SWING, TIMESTEP)
    j = avatar.joint_names.index("rightUpperArm_rz")
    angles, pen = [], 0.0
    for _ in range(round(SWING.duration / TIMESTEP)):
        cmd = drv.next()
        sim.set_command(
            1, Command.check(avatar, cmd.target, cmd.torque, cmd.k_stiff, cmd.target_velocity)
        )
        sim.step()
        angles.append(sim.qpos(1)[j])
        d = sim.data
        for c in d.contact[: d.ncon]:
            if "post" in (sim.model.geom(c.geom1).name + sim.model.geom(c.geom2).name):
                pen = max(pen, -float(c.dist))
    return np.degrees(angles), pen, sim


@pytest.fixture(scope="module")
def runs(avatar: AvatarModel) -> dict[Method, tuple[np.ndarray, float, MainSimulation]]:
    return {m: swing(avatar, m) for m in Method}


def test_oneway_ignores_contact_and_passes_through(runs: dict) -> None:  # type: ignore[type-arg]
    angles, pen, _ = runs[Method.ONEWAY]
    assert angles[-1] == pytest.approx(90.0, abs=0.5)
    assert pen > 0.02


def test_pliant_stops_at_the_post_without_passing_through(runs: dict) -> None:  # type: ignore[type-arg]
    angles, pen, _ = runs[Method.PLIANT]
    assert pen < 0.01
    assert angles.max() < 80.0  # held back by the post


def test_pd_strong_pushes_harder_than_pliant(runs: dict) -> None:  # type: ignore[type-arg]
    strong, _, _ = runs[Method.PD_STRONG]
    pliant, _, _ = runs[Method.PLIANT]
    assert strong.max() > pliant.max()


def test_without_contact_pliant_tracks_faster_than_both_pd_baselines(avatar: AvatarModel) -> None:
    def time_to(angles: np.ndarray, deg: float) -> int:
        return int(np.argmax(angles >= deg))

    pliant = time_to(swing(avatar, Method.PLIANT, post=False)[0], 85.0)
    strong = time_to(swing(avatar, Method.PD_STRONG, post=False)[0], 85.0)
    weak = time_to(swing(avatar, Method.PD_WEAK, post=False)[0], 85.0)
    assert 0 < pliant < strong < weak


def test_a_join_leaves_everyone_elses_state_exactly_as_it_was(avatar: AvatarModel) -> None:
    scene = Scene(
        "cube", (Prop("cube", "box", (0.1, 0.1, 0.1), (1.5, 0.0, 0.1), mass=2.0, vel=(0.3, 0, 0)),)
    )
    sim = MainSimulation(scene)
    sim.add_avatar(AvatarEntry(1, avatar, Method.PLIANT))
    drv = MethodDriver(avatar, Method.PLIANT, SWING, TIMESTEP)
    for _ in range(200):
        cmd = drv.next()
        sim.set_command(1, Command.check(avatar, cmd.target, cmd.torque))
        sim.step()
    twin = MainSimulation(scene)  # the same history, without the join
    twin.add_avatar(AvatarEntry(1, avatar, Method.PLIANT))
    twin.data.qpos[:], twin.data.qvel[:] = sim.data.qpos, sim.data.qvel
    twin.data.qacc_warmstart[:] = sim.data.qacc_warmstart
    before = sim.qpos(1), sim.qvel(1), sim.prop_state("cube")
    sim.add_avatar(AvatarEntry(2, avatar, Method.PD_WEAK, Placement(-2.0, 2.0, 0.0)))
    np.testing.assert_array_equal(sim.qpos(1), before[0])
    np.testing.assert_array_equal(sim.qvel(1), before[1])
    np.testing.assert_array_equal(sim.prop_state("cube")[0], before[2][0])
    np.testing.assert_array_equal(sim.prop_state("cube")[1], before[2][1])
    for _ in range(100):  # and it goes on exactly as it would have
        cmd = drv.next()
        for s in (sim, twin):
            s.set_command(1, Command.check(avatar, cmd.target, cmd.torque))
            s.step()
    # The state is carried bit for bit (above); afterwards the two rooms solve constraint
    # problems of different sizes (with the soles' contacts, the wire's grid puts them on
    # the floor), so they agree to the solver's tolerance, not to the last bit.
    np.testing.assert_allclose(sim.qpos(1), twin.qpos(1), atol=1e-6)


def _two_standing(avatar: AvatarModel, x2: float) -> MainSimulation:
    """Avatars 1 at the origin and 2 at (x2, 0), ten steps in."""
    sim = MainSimulation(Scene())
    sim.add_avatar(AvatarEntry(1, avatar))
    sim.add_avatar(AvatarEntry(2, avatar, placement=Placement(x2, 0.0, 0.0)))
    for _ in range(10):
        sim.step()
    return sim


def test_a_diverging_avatar_is_reset_alone(avatar: AvatarModel) -> None:
    sim = _two_standing(avatar, 2.0)
    other = sim.qpos(2)
    sim.data.qvel[sim.index(1).dofs][10] = 1e6  # a blow-up
    sim.step()
    assert sim.resets.get(1) == 1
    assert np.abs(sim.qvel(1)).max() < 1.0
    assert 2 not in sim.resets
    np.testing.assert_allclose(sim.qpos(2), other, atol=1e-6)


@pytest.mark.parametrize(
    ("field", "dof", "value", "reason"),
    [
        ("qpos", 10, np.nan, "not_finite"),  # a hinge, not a root slide
        ("qpos", 20, -np.inf, "not_finite"),
        ("qvel", 30, -np.inf, "not_finite"),
        ("qvel", 12, -150.0, "too_fast"),  # fast the other way
        ("qvel", 12, 150.0, "too_fast"),
        ("qpos", 1, -1500.0, "out_of_bounds"),  # the root's y slide
    ],
)
def test_each_kind_of_bad_state_resets_that_avatar_alone(
    avatar: AvatarModel, field: str, dof: int, value: float, reason: str
) -> None:
    # the room-wide check that runs twice a step must let none of them through
    sim = _two_standing(avatar, 2.0)
    other = sim.qpos(2)
    idx = sim.index(1)
    getattr(sim.data, field)[(idx.qpos if field == "qpos" else idx.dofs).start + dof] = value
    sim.step()
    assert sim.reset_reasons == {(1, reason): 1}
    assert np.isfinite(sim.qpos(1)).all() and np.abs(sim.qvel(1)).max() < 1.0
    np.testing.assert_allclose(sim.qpos(2), other, atol=1e-3)


def test_a_reset_never_puts_an_avatar_inside_another(avatar: AvatarModel) -> None:
    sim = _two_standing(avatar, 0.9)
    into = np.zeros(avatar.nv)
    into[avatar.joint_names.index("hips_tx")] = 0.9  # a target where avatar 2 stands
    sim.set_command(1, Command.check(avatar, into))
    sim.data.qvel[sim.index(1).dofs][10] = 1e6  # a blow-up: reset onto the target?
    sim.step()
    assert sim.resets == {1: 1}  # no: at rest in its own place, and 2 is left alone
    assert abs(sim.qpos(1)[0]) < 0.01
    for _ in range(50):  # the servos take it toward the target through the physics
        sim.step()
        assert np.abs(sim.qvel(2)).max() < 0.1
    assert 2 not in sim.resets


def test_a_first_pose_on_top_of_someone_is_not_taken(avatar: AvatarModel) -> None:
    sim = MainSimulation(Scene())
    sim.add_avatar(AvatarEntry(1, avatar))
    sim.add_avatar(AvatarEntry(2, avatar, placement=Placement(3.0, 0.0, 0.0)))
    on_top = np.zeros(avatar.nv)
    on_top[avatar.joint_names.index("hips_tx")] = 3.0
    assert not sim.reset_avatar(1, on_top)
    np.testing.assert_array_equal(sim.qpos(1), avatar.rest_qpos())
    beside = on_top.copy()
    beside[avatar.joint_names.index("hips_tx")] = 1.5
    assert sim.reset_avatar(1, beside)
    np.testing.assert_array_equal(sim.qpos(1), beside)


def test_a_oneway_avatar_takes_its_pose_even_inside_someone(avatar: AvatarModel) -> None:
    # ONEWAY is kinematic: it is its targets and passes through others by definition
    sim = MainSimulation(Scene())
    sim.add_avatar(AvatarEntry(1, avatar, Method.ONEWAY))
    sim.add_avatar(AvatarEntry(2, avatar, placement=Placement(3.0, 0.0, 0.0)))
    on_top = np.zeros(avatar.nv)
    on_top[avatar.joint_names.index("hips_tx")] = 3.0
    assert sim.reset_avatar(1, on_top)
    np.testing.assert_array_equal(sim.qpos(1), on_top)


def test_bad_commands_are_refused_with_a_reason(avatar: AvatarModel) -> None:
    sim = MainSimulation(Scene())
    sim.add_avatar(AvatarEntry(1, avatar))
    nan = np.zeros(avatar.nv)
    nan[5] = np.nan
    with pytest.raises(ConfigError, match="target must be 53 finite"):
        Command.check(avatar, nan)
    with pytest.raises(ConfigError, match="target must be 53 finite"):
        Command.check(avatar, np.zeros(3))
    with pytest.raises(ConfigError, match="torque must be 53 finite"):
        Command.check(avatar, np.zeros(avatar.nv), nan)
    with pytest.raises(ConfigError, match=r"k_stiff = 9.5 is out of range \[1.0, 9.0\]"):
        Command.check(avatar, np.zeros(avatar.nv), k_stiff=9.5)
    with pytest.raises(ConfigError, match="player 9"):
        sim.set_command(9, Command.check(avatar, np.zeros(avatar.nv)))
    with pytest.raises(ConfigError, match="already"):
        sim.add_avatar(AvatarEntry(1, avatar))
    huge = np.full(avatar.nv, 1e9)
    sim.set_command(1, Command.check(avatar, np.zeros(avatar.nv), huge))
    assert np.all(sim.commands[1].torque <= avatar.torque_limit)  # type: ignore[operator]


def test_commands_of_checked_records_are_still_clamped(avatar: AvatarModel) -> None:
    # the room's records were checked by the protocol layer: a Command made of one skips
    # the checks, never the clamps to the avatar's joint and torque limits
    hi = avatar.limits[1]
    far = np.where(np.isfinite(hi), hi + 1.0, 5.0)
    record = Record(far, check_k_stiff(3.0), np.full(avatar.nv, -1e9))
    cmd = Command.of_record(avatar, record)
    np.testing.assert_array_equal(cmd.target, np.minimum(far, hi))
    np.testing.assert_array_equal(cmd.torque, -avatar.torque_limit)
    assert cmd.k_stiff == 3.0
    tracked = cmd.with_torque(avatar, np.full(avatar.nv, 1e9))  # a thin client's, the room's
    np.testing.assert_array_equal(tracked.torque, avatar.torque_limit)
    np.testing.assert_array_equal(tracked.target, cmd.target)
    with pytest.raises(ConfigError, match="not finite"):
        cmd.with_torque(avatar, np.full(avatar.nv, np.nan))


def test_avatars_placed_into_each_other_pass_through_until_they_are_clear(
    avatar: AvatarModel,
) -> None:
    # side by side 0.9 m apart, the rest poses' spread arms reach into each other: before
    # ghosts, both were thrown apart, reset to the same poses and thrown apart again, at
    # every tick (a bot joining beside a headset performer froze both)
    sim = MainSimulation(Scene())
    sim.add_avatar(AvatarEntry(1, avatar))
    sim.add_avatar(AvatarEntry(2, avatar, placement=Placement(0.0, 0.9, 0.0)))
    assert 2 in sim.ghosts and 1 not in sim.ghosts
    rest = avatar.rest_qpos()
    for pid in (1, 2):
        sim.set_command(pid, Command.check(avatar, rest))
    for _ in range(250):
        sim.step()
    assert sim.resets == {}  # passing through: nobody is thrown
    assert 2 in sim.ghosts  # still inside
    away = rest.copy()
    away[avatar.joint_names.index("hips_ty")] = 1.0  # the servos walk it 1 m aside
    sim.set_command(2, Command.check(avatar, away))
    for _ in range(1500):
        sim.step()
        if 2 not in sim.ghosts:
            break
    assert 2 not in sim.ghosts, "a ghost clear of everyone gets its collisions back"
    assert sim.resets == {}
    geoms = sim.room.geom_player == 2
    np.testing.assert_array_equal(
        sim.model.geom_contype[geoms], sim.model.geom_contype[sim.room.geom_player == 1]
    )
    # and it collides again: back at its place, its arms meet avatar 1's
    sim.set_command(2, Command.check(avatar, rest))
    touching = 0
    for _ in range(1500):
        sim.step()
        d = sim.data
        owner = sim.room.geom_player[d.contact.geom[: d.ncon]]
        touching = max(touching, int(((owner == 1).any(axis=1) & (owner == 2).any(axis=1)).sum()))
    assert touching > 0
