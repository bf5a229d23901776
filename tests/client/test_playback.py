"""Playback of a snapshot stream whose other avatars come every other snapshot."""

from __future__ import annotations

import numpy as np

from pliant.client.playback import Playback, slerp
from pliant.shared.protocol import AvatarBodies, PlayerId, Snapshot

ONE = np.array([[1.0, 0.0, 0.0, 0.0]])
Z90 = np.array([[np.sqrt(0.5), 0.0, 0.0, np.sqrt(0.5)]])


def _snap(t: float, bodies: dict[int, tuple[float, np.ndarray]], **kw: object) -> Snapshot:
    return Snapshot(
        round(t * 500),
        t,
        [AvatarBodies(PlayerId(p), np.array([[x, 0.0, 1.0]]), q) for p, (x, q) in bodies.items()],
        **kw,  # type: ignore[arg-type]
    )


def test_an_avatar_carried_every_other_snapshot_moves_between_its_samples() -> None:
    play = Playback()
    for i in range(12):
        t = 1 + i / 60
        bodies = {7: (t, ONE)}
        if i % 2 == 0:
            bodies[9] = (t, ONE)
        play.push(_snap(t, bodies, full=i == 0))
    for t in np.linspace(1 + 2 / 60, 1 + 10 / 60, 97):
        pose = play.sample(float(t))
        assert abs(pose[9][0][0, 0] - t) < 1e-9 and abs(pose[7][0][0, 0] - t) < 1e-9
    # past its newest sample (1 + 10/60), its next not come: held there
    assert play.sample(1 + 10.5 / 60)[9][0][0, 0] == 1 + 10 / 60


def test_between_four_samples_it_follows_the_curve_through_them_a_quadratic_exactly() -> None:
    def x(t: float) -> float:
        return 3 * (t - 1) ** 2 - (t - 1)

    play = Playback()
    for i in range(12):
        t = 1 + i / 60
        bodies = {7: (0.0, ONE)}
        if i % 2 == 0:
            bodies[9] = (x(t), -Z90 if i == 4 else Z90)  # a sign flip changes nothing
        play.push(_snap(t, bodies, full=i == 0))
    for t in np.linspace(1 + 2 / 60, 1 + 8 / 60, 31):
        pos, quat = play.sample(float(t))[9]
        assert abs(pos[0, 0] - x(float(t))) < 1e-9
        np.testing.assert_allclose(np.abs(quat), np.abs(Z90), atol=1e-12)
    straight = Playback(curve=False)
    for i in range(0, 12, 2):
        straight.push(_snap(1 + i / 60, {9: (x(1 + i / 60), ONE)}, full=i == 0))
    assert abs(straight.sample(1 + 5 / 60)[9][0][0, 0] - x(1 + 5 / 60)) > 1e-4  # a chord


def test_quaternions_slerp_and_take_the_short_way() -> None:
    half = slerp(ONE, Z90, 0.5)
    np.testing.assert_allclose(half, [[np.cos(np.pi / 8), 0, 0, np.sin(np.pi / 8)]], atol=1e-12)
    np.testing.assert_allclose(np.abs(slerp(ONE, -ONE, 0.5)), ONE, atol=1e-12)


def test_full_snapshots_and_leaves_drop_players_and_time_going_back_starts_afresh() -> None:
    play = Playback()
    play.push(_snap(1.0, {7: (0.0, ONE), 9: (2.0, ONE)}, full=True))
    play.push(_snap(1.1, {7: (1.0, ONE)}))
    assert sorted(play.sample(1.1)) == [7, 9]  # 9 not carried: still there
    play.push(_snap(1.2, {7: (1.0, ONE)}, left=[PlayerId(9)]))
    assert sorted(play.sample(1.2)) == [7]
    play.push(_snap(1.3, {9: (1.0, ONE)}, full=True))
    assert sorted(play.sample(1.3)) == [9]
    play.push(_snap(0.5, {4: (1.0, ONE)}))
    assert sorted(play.sample(0.5)) == [4]
