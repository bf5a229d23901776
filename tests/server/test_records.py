"""A player's records through the room's edge (`push`) and tick (`apply_records`) into a
real MainSimulation: an honest client that falls behind degrades (hold, decay to PD) and
is not reset. The client is a replaying bot's stream (what `pliant load`, the flood test
and the netns runs play), sent at the room's own pace except for the stalls of a starved
client: during one nothing arrives, after it everything made meanwhile at once."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import pytest

from pliant.client.replay import UpstreamStream, record_stream
from pliant.server.player import Player
from pliant.server.records import apply_records, push
from pliant.server.simulation import MainSimulation
from pliant.shared.avatar import TIMESTEP, AvatarModel
from pliant.shared.config import Method
from pliant.shared.protocol import JitterBuffer, PlayoutStatus, Snapshot, Upstream
from pliant.shared.protocol.messages import PlayerId
from pliant.shared.room.model import AvatarEntry, Placement
from pliant.shared.room.scene import Scene

BATCH = 10


@pytest.fixture(scope="module")
def punch() -> UpstreamStream:
    return record_stream("clip:punch")  # one loop of it, as `pliant load` records


def play(
    avatar: AvatarModel, stream: UpstreamStream, stalls: Sequence[tuple[int, int]], ticks: int
) -> tuple[MainSimulation, dict[PlayoutStatus, int], Player]:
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
    return sim, statuses, player


def test_an_honest_client_that_stalls_is_held_then_decays_without_a_reset(
    avatar: AvatarModel, punch: UpstreamStream
) -> None:
    # stalls of 80 to 200 ms (into the decay) over a punch, wherever they fall
    stalls = [(300 + 260 * k, n) for k, n in enumerate((40, 60, 80, 100) * 3)]
    sim, statuses, _ = play(avatar, punch, stalls, 3500)
    assert statuses.get(PlayoutStatus.HOLDING, 0) > 0, statuses
    assert statuses.get(PlayoutStatus.DECAYING, 0) > 0, statuses
    assert sim.resets == {}, sim.reset_reasons


@pytest.mark.parametrize("stall", [(824, 120), (771, 160), (891, 120), (700, 400)])
def test_an_honest_client_that_stalls_past_the_decay_recovers_without_a_reset(
    avatar: AvatarModel, punch: UpstreamStream, stall: tuple[int, int]
) -> None:
    # 240-800 ms of PD alone: the body is far off the client's tracking state when the
    # records come back. Before the resync, fed torques made for that state, the first
    # three stalls spun a light link past MAX_SPEED in the punch's fast end (too_fast)
    sim, statuses, _ = play(avatar, punch, [stall], sum(stall) + 600)
    assert statuses.get(PlayoutStatus.STARVED, 0) > 0, statuses
    assert sim.resets == {}, sim.reset_reasons


def test_a_stall_past_the_decay_puts_the_avatar_back_on_the_clients_motion(
    avatar: AvatarModel, punch: UpstreamStream
) -> None:
    # the body [rad] as far from the client's as a stall leaves it; after the records came
    # back, as close to them as an avatar that never stalled (before the loop wraps, at
    # step 1067, where the replayed targets jump and both are far off)
    stalled = [_off(*play(avatar, punch, [(824, 200)], n), punch) for n in (1024, 1040, 1060)]
    steady = [_off(*play(avatar, punch, [], n), punch) for n in (1040, 1060)]
    assert stalled[0] > 0.3, stalled  # the stall's last tick: PD alone, the client moved on
    assert stalled[1] < steady[0] + 0.05, (stalled, steady)  # the records came back at 1024
    # the burst raised the buffer's lag, which grows by playing a record twice every 10
    # ticks (each a torque applied once too often): 0.06 rad measured, 0.94 without the resync
    assert stalled[2] < steady[1] + 0.1, (stalled, steady)


def _off(
    sim: MainSimulation, statuses: dict[PlayoutStatus, int], p: Player, s: UpstreamStream
) -> float:
    """How far [rad] the avatar's joints (the root's hinges and the limbs) are from the
    client's target of the step the room played last."""
    step = sim.tick - 1 - p.jitter.stats().lag
    return float(np.abs(sim.qpos(1) - s.targets[step % s.length])[3:].max())


def test_a_resync_never_puts_an_avatar_into_another(avatar: AvatarModel) -> None:
    sim = MainSimulation(Scene(), TIMESTEP)
    sim.add_avatar(AvatarEntry(1, avatar, Method.PLIANT))
    sim.add_avatar(AvatarEntry(2, avatar, Method.PLIANT, Placement(3.0, 0.0, 0.0)))
    before, vel = sim.qpos(1), np.ones(avatar.nv)
    on_top = np.zeros(avatar.nv)
    on_top[avatar.joint_names.index("hips_tx")] = 3.0
    assert not sim.resync_avatar(1, on_top, vel)
    np.testing.assert_array_equal(sim.qpos(1), before)
    np.testing.assert_array_equal(sim.qvel(1), np.zeros(avatar.nv))
    beside = on_top.copy()
    beside[avatar.joint_names.index("hips_tx")] = 1.5
    assert sim.resync_avatar(1, beside, vel)
    np.testing.assert_array_equal(sim.qpos(1), beside)
    np.testing.assert_array_equal(sim.qvel(1), vel)
    assert sim.resets == {}  # a resync is no reset


def test_an_upstream_too_late_is_dropped_and_counted_not_applied(
    server, http, new_room, hello, wire, avatar
) -> None:
    # Issue 15, through the real server: a batch that arrives long after its tick (here
    # 1.4 s: a queue in front of the server) is dropped and counted
    # (pliant_upstream_records_late_total, the jitter buffer's `late` and `beyond_cap`),
    # never applied (the snapshots' echo does not move) and does not move the lag; on
    # main, after 500 starved ticks, the buffer re-anchored on it and played it. Batches
    # on time again play at once, without a resync.
    room = new_room("late", max_lag_s=0.1)  # the room's setting reaches the buffer
    targets = np.zeros((BATCH, avatar.nv))

    def batch(first: int) -> Upstream:
        return Upstream(first, targets, np.ones(BATCH), targets)

    def late_total() -> float:
        return wire.metric(http.get("/metrics").text, "pliant_upstream_records_late_total", "late")

    def jitter() -> dict[str, Any]:
        (p,) = room.info()["players"]
        return dict(p["jitter"])

    async def snapshot(pred: Callable[[Snapshot], bool]) -> Snapshot:
        while not pred(snap := await peer.next(Snapshot)):
            pass
        return snap

    async def scenario() -> None:
        nonlocal peer
        peer = await wire.Peer.open(server.ws_url("late"))
        w = await peer.join(hello("queued"))
        s0 = w.server_step
        await peer.send(batch(s0))
        played = await snapshot(lambda s: s.echo == s0 + BATCH - 1)
        lag = jitter()["lag"]
        assert 0 < jitter()["cap"] - lag <= 0.1 / TIMESTEP  # the lag within 0.1 s of its cap
        # 700 ticks on (held, decayed, then 600 ticks on PD alone: past main's resync)
        await snapshot(lambda s: s.tick >= played.tick + 700)
        await peer.send(batch(s0 + BATCH))  # contiguous, 1.4 s after its tick
        await wire.until(lambda: late_total() == BATCH, what="the late records counted")
        stats = jitter()
        assert stats["counts"]["late"] == BATCH
        assert stats["counts"]["beyond_cap"] == 1
        assert stats["lag"] == lag  # not dragged after them
        now = await peer.next(Snapshot)
        assert now.echo == s0 + BATCH - 1  # never applied
        # on time again: the records for 200 ms on (a loaded loop answers in tens of ms)
        first = now.tick + 100 - lag
        await peer.send(batch(first))
        await snapshot(lambda s: s.echo is not None and s.echo >= first)
        assert jitter()["counts"]["resyncs"] == 0
        await peer.leave()

    peer: Any = None
    wire.run(scenario())
