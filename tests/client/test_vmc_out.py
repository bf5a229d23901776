"""The generated pose goes out over VMC with /VMC/Ext/T on the real clock, frames due on a
fixed grid, to a real receiver over UDP on loopback."""

from __future__ import annotations

import asyncio
from types import SimpleNamespace

import numpy as np
import pytest

from pliant.client.input.vmc import VmcReceiver
from pliant.client.player import Player
from pliant.client.sources import make_source
from pliant.client.vmc_out import forward_vmc
from pliant.shared.avatar import build_avatar
from pliant.shared.errors import ConfigError
from pliant.shared.protocol import AvatarBodies, Snapshot

DEADLINE_S = 5.0


def _player(fake_server: SimpleNamespace) -> Player:
    """A Player as after its join (a Welcome, then a Snapshot with its avatar in it)."""
    player = Player("ws://127.0.0.1:1/unused", make_source("clip:walk", build_avatar()))
    player.welcome = fake_server.welcome(player.avatar)
    assert player.player_id is not None
    nb = len(player.avatar.bodies)
    pos = np.zeros((nb, 3))
    pos[0] = [0.2, -0.1, 0.95]
    quats = np.tile([1.0, 0.0, 0.0, 0.0], (nb, 1))
    player.latest = Snapshot(1, 0.0, [AvatarBodies(player.player_id, pos, quats)])
    return player


class Stop(Exception):
    pass


def test_vmc_time_is_the_clock_and_frames_keep_their_grid(fake_server: SimpleNamespace) -> None:
    player = _player(fake_server)
    now = [100.0]
    slept: list[float] = []

    async def sleep(dt: float) -> None:  # every wait overruns by 7 ms of the clock
        slept.append(dt)
        now[0] += dt + 0.007
        if len(slept) == 5:
            raise Stop

    def clock() -> float:
        return now[0]

    async def forward(port: int) -> None:
        await forward_vmc(player, "127.0.0.1", port, 50.0, clock=clock, sleep=sleep)

    with VmcReceiver("127.0.0.1", 0) as rx:
        with pytest.raises(Stop):
            asyncio.run(forward(rx.address[1]))
        assert rx.wait_for_frames(5, DEADLINE_S)
        last_t = rx.sender_time
        pose = rx.latest_pose()
    # frames went out at 0, 27, 47, 67 and 87 ms of the clock: T is the time since the
    # start, and each wait ends on the 20 ms grid however late the last one woke
    assert last_t == pytest.approx(0.087, abs=1e-6)
    np.testing.assert_allclose(slept, [0.02, 0.013, 0.013, 0.013, 0.013], atol=1e-9)
    assert pose is not None
    np.testing.assert_allclose(pose.root_position, [0.2, -0.1, 0.95], atol=1e-6)


def test_a_bad_rate_is_named(fake_server: SimpleNamespace) -> None:
    with pytest.raises(ConfigError, match="rate"):
        asyncio.run(forward_vmc(_player(fake_server), "127.0.0.1", 9, 0.0))
