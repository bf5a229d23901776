"""A player's records through the room's edge (`push`) and tick (`apply_records`) into a
real MainSimulation: an honest client that falls behind degrades (hold, decay to PD) and
is not reset. The client is a replaying bot's stream (what `pliant load`, the flood test
and the netns runs play), sent at the room's own pace except for the stalls of a starved
client: during one nothing arrives, after it everything made meanwhile at once."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pytest

from pliant.client.replay import UpstreamStream, record_stream
from pliant.server.player import Player
from pliant.server.records import apply_records, push
from pliant.server.simulation import MainSimulation
from pliant.shared.avatar import TIMESTEP, AvatarModel
from pliant.shared.config import Method
from pliant.shared.protocol import JitterBuffer, PlayoutStatus, Upstream
from pliant.shared.protocol.messages import PlayerId
from pliant.shared.room.model import AvatarEntry
from pliant.shared.room.scene import Scene

BATCH = 10


@pytest.fixture(scope="module")
def punch() -> UpstreamStream:
    return record_stream("clip:punch")  # one loop of it, as `pliant load` records


def play(
    avatar: AvatarModel, stream: UpstreamStream, stalls: Sequence[tuple[int, int]], ticks: int
) -> tuple[MainSimulation, dict[PlayoutStatus, int]]:
    """Tick a room of one replaying player; `stalls`: (first tick, ticks) in which its
    batches are held back (a starved client), then pushed at once."""
    sim = MainSimulation(Scene(), TIMESTEP)
    sim.add_avatar(AvatarEntry(1, avatar, Method.PLIANT))
    player = Player(PlayerId(1), "honest", avatar, Method.PLIANT, "full", JitterBuffer(TIMESTEP))
    made: list[Upstream] = []
    statuses: dict[PlayoutStatus, int] = {}
    step = 0
    for tick in range(ticks):
        now = tick * TIMESTEP
        while (step + BATCH) * TIMESTEP <= now + 1e-12:  # the client's batches, due now
            i = (step + np.arange(BATCH)) % stream.length
            made.append(
                Upstream(
                    step,
                    stream.targets[i],
                    np.ones(BATCH),
                    torques=stream.torques[i],
                    target_velocities=stream.target_velocities[i],
                )
            )
            step += BATCH
        if not any(a <= tick < a + n for a, n in stalls):
            for msg in made:
                push(player, msg, now)
            made.clear()
        assert apply_records(sim, [player], sim.tick, now) == 0
        assert player.status is not None
        statuses[player.status] = statuses.get(player.status, 0) + 1
        sim.step()
    return sim, statuses


def test_an_honest_client_that_stalls_is_held_then_decays_without_a_reset(
    avatar: AvatarModel, punch: UpstreamStream
) -> None:
    # stalls of 80 to 200 ms (into the decay) over a punch, wherever they fall
    stalls = [(300 + 260 * k, n) for k, n in enumerate((40, 60, 80, 100) * 3)]
    sim, statuses = play(avatar, punch, stalls, 3500)
    assert statuses.get(PlayoutStatus.HOLDING, 0) > 0, statuses
    assert statuses.get(PlayoutStatus.DECAYING, 0) > 0, statuses
    assert sim.resets == {}, sim.reset_reasons


# Was a strict xfail (issue 15): these two stalls past the hold and the decay reset the
# avatar (too_fast: the feedforward spun the light neck past MAX_SPEED about 150 ticks
# later, in the punch's fast end). Both pass since the punch's planted feet (branch
# `feet`: its legs put on the floor) changed its targets; the cause is not shown fixed.
@pytest.mark.parametrize("stall", [(824, 120), (771, 160)])
def test_an_honest_client_that_stalls_past_the_decay_recovers_without_a_reset(
    avatar: AvatarModel, punch: UpstreamStream, stall: tuple[int, int]
) -> None:
    sim, statuses = play(avatar, punch, [stall], sum(stall) + 600)
    assert statuses.get(PlayoutStatus.STARVED, 0) > 0, statuses
    assert sim.resets == {}, sim.reset_reasons
