"""The performer's client: its batches are the client step, both ends read the same numbers
off them, and its joins (a wrong avatar, a server that is not there) fail as they should."""

from __future__ import annotations

import asyncio
import itertools
from types import SimpleNamespace

import numpy as np
import pytest

from pliant.client.driver import MethodDriver
from pliant.client.net import ServerGone
from pliant.client.player import HashMismatch, Player, PlayerOptions
from pliant.client.scenarios import role_motion
from pliant.shared.avatar import TIMESTEP, AvatarModel
from pliant.shared.config import Method, check_k_stiff
from pliant.shared.protocol import Bye, Hello, Upstream, decode, encode
from pliant.shared.protocol.jitter import records_of


def _player(avatar: AvatarModel, **options: object) -> Player:
    return Player(
        "ws://127.0.0.1:9/ws/x", role_motion("hug", "actor", avatar), PlayerOptions(**options)
    )  # type: ignore[arg-type]


def test_a_batch_is_the_client_step_packed(avatar: AvatarModel) -> None:
    player = _player(avatar, keep_log=True)
    twin = MethodDriver(
        avatar,
        Method.PLIANT,
        role_motion("hug", "actor", avatar),
        TIMESTEP,
        use_target_velocity=True,
    )
    for first in (0, 4):
        up = player.batch(4)
        assert up.first_step == first and up.n == 4
        for i in range(4):
            cmd = twin.next()
            np.testing.assert_array_equal(up.targets[i], cmd.target)
            np.testing.assert_array_equal(up.target_velocities[i], cmd.target_velocity)  # type: ignore[index]
            np.testing.assert_array_equal(up.torques[i], cmd.torque)  # type: ignore[index,arg-type]
            np.testing.assert_array_equal(player.stats.tracking_q[first + i], cmd.tracking_q)  # type: ignore[arg-type]
    assert player.step == 8 and player.stats.batches == 2


def test_the_server_decodes_exactly_the_numbers_the_client_tracked_on(avatar: AvatarModel) -> None:
    stiff = check_k_stiff(3.3)
    player = Player(
        "ws://127.0.0.1:9/ws/x",
        role_motion("hug", "actor", avatar),
        stiffness=lambda: stiff,
    )
    up = player.batch(10)
    wire = decode(encode(up))
    assert isinstance(wire, Upstream)
    for name in ("targets", "k_stiff", "torques", "target_velocities"):
        np.testing.assert_array_equal(getattr(wire, name), getattr(up, name), err_msg=name)
    # k_stiff on the wire's 2^-8 grid, the value the tracking simulation used
    assert set(up.k_stiff.tolist()) == {round(3.3 * 256) / 256}
    assert all(r.k_stiff == up.k_stiff[0] for r in records_of(wire))


def test_a_thin_client_sends_targets_only_and_tracks_nothing(avatar: AvatarModel) -> None:
    player = _player(avatar, mode="thin", keep_log=True)
    up = player.batch(5)
    assert up.torques is None and up.target_velocities is not None
    assert player.driver is not None and player.driver.tracker is None
    assert player.stats.tracking_q == {}


def test_a_method_without_feedforward_sends_zero_torques_in_full_mode(avatar: AvatarModel) -> None:
    up = _player(avatar, method=Method.PD_WEAK).batch(3)
    assert up.torques is not None and not up.torques.any()


def test_a_server_that_built_another_avatar_is_refused_by_the_client(
    avatar: AvatarModel, fake_server: SimpleNamespace
) -> None:
    welcome = fake_server.welcome(avatar, avatar_hash="f" * 64)

    async def main() -> None:
        async with fake_server.serve(lambda hello: welcome) as srv:
            player = Player(
                srv.url, role_motion("stance", "other", avatar), description=avatar.description
            )
            with pytest.raises(HashMismatch, match="client and server versions differ"):
                await player.run(1.0)
            await srv.closed.wait()
            hello = srv.connections[0][0]
            assert isinstance(hello, Hello) and hello.method is Method.PLIANT

    asyncio.run(main())


def test_a_server_that_is_not_there_is_retried_with_backoff_then_given_up(
    avatar: AvatarModel,
) -> None:
    waits: list[float] = []

    async def sleep(s: float) -> None:  # no wall clock: record what the player waited
        waits.append(s)

    player = Player(
        "ws://127.0.0.1:9/ws/x",  # the discard port: nobody listens
        role_motion("stance", "other", avatar),
        PlayerOptions(retries=3, backoff_s=0.5),
        sleep=sleep,
    )
    with pytest.raises(ServerGone, match="gave up after 3 retries"):
        asyncio.run(player.run(1.0))
    assert waits == [0.5, 1.0, 2.0]


def test_a_finished_player_says_bye(avatar: AvatarModel, fake_server: SimpleNamespace) -> None:
    async def main() -> None:
        async with fake_server.serve(lambda hello: fake_server.welcome(avatar)) as srv:
            clock = iter(np.arange(0.0, 1e3, 0.001))  # a clock that runs ahead: no waits
            player = Player(
                srv.url,
                role_motion("stance", "other", avatar),
                PlayerOptions(batch=10),
                clock=lambda: float(next(clock)),
            )
            stats = await player.run(0.1)
            await srv.closed.wait()
            sent = srv.connections[0]
            assert stats.steps == 50 and stats.batches == 5
            ups = [m for m in sent if isinstance(m, Upstream)]
            assert [u.first_step for u in ups] == [0, 10, 20, 30, 40]
            assert isinstance(sent[-1], Bye) and sent[-1].reason == "done"

    asyncio.run(main())


def test_the_tracking_model_is_built_before_the_socket_opens(
    avatar: AvatarModel, fake_server: SimpleNamespace
) -> None:
    """Built once welcomed, a bot's tracking model (a compile, seconds on a busy machine)
    held the loop while another bot of the process had opened its socket, and the server
    closed that one for want of a Hello."""
    built_at_hello: list[bool] = []

    async def main() -> None:
        def answer(hello: Hello) -> object:
            built_at_hello.append(player.driver is not None and player.driver.tracker is not None)
            return fake_server.welcome(avatar)

        async with fake_server.serve(answer) as srv:
            clock = iter(np.arange(0.0, 1e3, 0.001))
            player = Player(
                srv.url,
                role_motion("stance", "other", avatar),
                PlayerOptions(batch=10),
                clock=lambda: float(next(clock)),
            )
            await player.run(0.02)
            await srv.closed.wait()

    asyncio.run(main())
    assert built_at_hello == [True]


def test_a_halted_player_queues_no_more_records_but_stays_connected(
    avatar: AvatarModel, fake_server: SimpleNamespace
) -> None:
    """`halted` (set by `pliant bot`'s SIGTERM handler): nothing more goes out ahead of the
    Bye, and the link stays open for it."""

    turns: list[float] = []  # the player's waits: one per turn of its step loop

    async def sleep(s: float) -> None:
        turns.append(s)
        await asyncio.sleep(0)

    async def main() -> None:
        async with fake_server.serve(lambda hello: fake_server.welcome(avatar)) as srv:
            clock = iter(np.arange(0.0, 1e3, 0.001))  # runs ahead: the player never waits
            player = Player(
                srv.url,
                role_motion("stance", "other", avatar),
                PlayerOptions(batch=10),
                clock=lambda: float(next(clock)),
                sleep=sleep,
            )
            playing = asyncio.create_task(player.run())
            while player.stats.batches < 3:
                await asyncio.sleep(0)
            player.halted = True
            sent, seen = player.stats.batches, len(turns)
            while len(turns) < seen + 40:  # 20 turns of its loop at least
                await asyncio.sleep(0)
            assert player.stats.batches <= sent + 1  # one may have been on its way
            assert player.link is not None and not player.link.closed.is_set()
            await player.link.send(Bye("terminated"))
            player.stop()
            await playing
            await srv.closed.wait()
            msgs = srv.connections[0]
            assert isinstance(msgs[-1], Bye) and msgs[-1].reason == "terminated"

    asyncio.run(main())


@pytest.mark.parametrize("max_behind_s", [None, 0.1])
def test_a_player_behind_its_clock_keeps_to_it_by_leaving_steps_out(
    avatar: AvatarModel, fake_server: SimpleNamespace, max_behind_s: float | None
) -> None:
    # A clock that runs 3x faster than the player makes steps (each of its 3 readings a
    # batch is 20 ms on; a batch is 20 ms of motion): without max_behind_s the player sends
    # every step, ever later (the bursts of late batches a server's jitter buffer had to
    # cover); with it, it leaves steps out and each batch is sent within max_behind_s +
    # one batch of its due time.
    async def main() -> None:
        async with fake_server.serve(lambda hello: fake_server.welcome(avatar)) as srv:
            ticks = iter(np.arange(0.0, 1e3, 0.02))
            readings: list[float] = []

            def clock() -> float:
                readings.append(float(next(ticks)))
                return readings[-1]

            player = Player(
                srv.url,
                role_motion("stance", "other", avatar),
                PlayerOptions(batch=10, max_behind_s=max_behind_s, keep_log=True),
                clock=clock,
            )
            stats = await player.run(1.0)
            await srv.closed.wait()
            firsts = [m.first_step for m in srv.connections[0] if isinstance(m, Upstream)]
            gaps = [b - a - 10 for a, b in itertools.pairwise(firsts)]
            if max_behind_s is None:
                assert set(gaps) == {0} and stats.skipped_steps == 0
                return
            assert stats.skipped_steps == sum(gaps) > 0
            assert stats.steps + stats.skipped_steps >= 490  # the 1 s of steps, on the clock
            assert stats.steps < 400  # of which it made what it could
            wall = stats.step_wall
            t0 = min(wall.values())
            for first in firsts[1:]:  # made within max_behind_s + a batch of its due time
                assert wall[first] - t0 - (first + 10) * TIMESTEP <= max_behind_s + 0.02 + 0.05

    asyncio.run(main())
