"""What a tracking client's Upstream costs and what it keeps (issue 13): a whole-body clip,
recorded through the client's own step on its grids (`tracking_encoding`, protocol 3),
sent as the replaying bots send it, costs at most UP_BUDGET_KBPS, and the room, fed the
decoded frames, follows the client's tracking simulation within the fidelity budget."""

from __future__ import annotations

import numpy as np
import pytest

from pliant.bench.motion import run_clip
from pliant.client.driver import TRACKED_TARGET_BITS, MethodDriver, tracking_encoding
from pliant.client.replay import ReplayFrames, UpstreamStream, record_stream
from pliant.client.sources import make_source
from pliant.server.player import Player
from pliant.server.records import apply_records, push
from pliant.server.simulation import MainSimulation
from pliant.shared.avatar import TIMESTEP, AvatarModel
from pliant.shared.config import Method
from pliant.shared.protocol import (
    JitterBuffer,
    Upstream,
    UpstreamEncoding,
    UpstreamHistory,
    decode,
    encode,
)
from pliant.shared.protocol.messages import PlayerId
from pliant.shared.room.model import AvatarEntry
from pliant.shared.room.scene import Scene

BATCH = 10  # records per batch, as every client sends them: 50 frames a second
#: The design's bound for a whole-body clip at 10 records a batch: measured 14.8 kB/s on
#: the punch and 13.5 on the walk (main before protocol 3: 41.9 and 38.1).
UP_BUDGET_KBPS = 16.0
FIDELITY_BUDGET_RAD = 2e-3  # RMS over the network (issue 13)


@pytest.fixture(scope="module")
def punch() -> UpstreamStream:
    return record_stream("clip:punch")  # one loop, as the replaying bots record it


def _kbps(stream: UpstreamStream) -> float:
    """kB/s of one loop of the stream's frames as a bot sends them: the seam key-coded,
    every other batch delta-coded, 50 batches a second."""
    frames = ReplayFrames(stream, BATCH)
    sent = [frames.frame(j, BATCH * j, key=j == 0) for j in range(frames.positions)]
    return sum(map(len, sent)) / len(sent) * (1.0 / (BATCH * stream.timestep)) / 1e3


def test_a_whole_body_clip_costs_at_most_the_budget_at_ten_records_a_batch(
    avatar: AvatarModel, punch: UpstreamStream
) -> None:
    assert punch.encoding == tracking_encoding(avatar)  # the client's own step chose it
    assert _kbps(punch) <= UP_BUDGET_KBPS
    assert _kbps(record_stream("clip:walk")) <= UP_BUDGET_KBPS


def test_the_server_decodes_the_stream_on_its_grids_bit_for_bit(
    avatar: AvatarModel, punch: UpstreamStream
) -> None:
    """The frames carry the steps per column once (the key batch) and the delta batches
    decode to exactly the values the client tracked on, torque columns 2^8 N apart at
    the root and 2^-3 N m at a finger."""
    e = punch.encoding
    steps = np.ldexp(1.0, -np.asarray(e.bits("torques")))
    assert steps[:3].tolist() == [256.0, 256.0, 256.0]  # the root's forces (kv 5000)
    assert steps.min() <= 2**-3 and steps.max() / steps.min() >= 2**11  # a finger: kv 0.085
    frames = ReplayFrames(punch, BATCH)
    server = UpstreamHistory()
    for j in range(frames.positions):
        got = decode(frames.frame(j, BATCH * j, key=j == 0), upstream=server)
        assert isinstance(got, Upstream)
        rows = slice(BATCH * j, BATCH * (j + 1))
        np.testing.assert_array_equal(got.torques, punch.torques[rows])
        np.testing.assert_array_equal(got.targets, punch.targets[rows])
        np.testing.assert_array_equal(got.target_velocities, punch.target_velocities[rows])
    joints = punch.targets[:, 6:] * (1 << TRACKED_TARGET_BITS)
    assert np.array_equal(joints, np.round(joints))  # on the joints' 2^-6 rad grid


def _room_fidelity(avatar: AvatarModel, encoding: UpstreamEncoding | None, seconds: float) -> float:
    """The client's own step (`MethodDriver`, PLIANT, the punch) in batches of BATCH,
    encoded and decoded by the codec (one history each end, as on a connection), through
    the room's edge (`push`, the jitter buffer) and tick (`apply_records`) into a real
    MainSimulation beside the floor, each batch arriving when it is due: the hinges of the
    room's avatar after each step against the tracking simulation's after the step the
    room played (`Player.applied_step`, what a snapshot echoes), from 0.5 s on. -> RMS
    [rad], the figure of `pliant bench motion` and of the live bots of `bench room`."""
    drv = MethodDriver(
        avatar, Method.PLIANT, make_source("clip:punch", avatar), TIMESTEP, encoding=encoding
    )
    sim = MainSimulation(Scene(), TIMESTEP)
    sim.add_avatar(AvatarEntry(1, avatar, Method.PLIANT))
    player = Player(PlayerId(1), "bot", avatar, Method.PLIANT, "full", JitterBuffer(TIMESTEP))
    client, server = UpstreamHistory(), UpstreamHistory()
    after: dict[int, np.ndarray] = {}  # step -> the tracking state after it
    n = round(seconds / TIMESTEP)
    errs = []
    for tick in range(n):
        now = tick * TIMESTEP
        if tick % BATCH == 0:  # the client makes a batch, sent when its last step is due
            cmds = [drv.next() for _ in range(BATCH)]
            batch = Upstream(
                cmds[0].step,
                np.array([c.target for c in cmds]),
                np.array([c.k_stiff for c in cmds]),
                torques=np.array([c.torque for c in cmds]),
                target_velocities=np.array([c.target_velocity for c in cmds]),
                encoding=drv.encoding,
            )
            for c in cmds[1:]:
                after[c.step - 1] = np.asarray(c.tracking_q)
            after[cmds[-1].step] = np.asarray(drv.tracking_qpos)
            msg = decode(encode(batch, upstream=client), upstream=server)
            assert isinstance(msg, Upstream)
            push(player, msg, now)
        assert apply_records(sim, [player], sim.tick, now) == 0
        sim.step()
        step = player.applied_step
        if step is None or now < 0.5:
            continue
        errs.append(sim.qpos(1)[3:] - after[step][3:])
    assert sim.resets.get(1, 0) == 0 and len(errs) > 200
    return float(np.sqrt(np.mean(np.square(errs))))


def test_the_main_simulation_follows_the_tracking_one_within_the_fidelity_budget(
    avatar: AvatarModel,
) -> None:
    """The steps per column cost fidelity (the torque's rounding is what moves the main
    simulation off the tracking one): `pliant bench motion`'s figure for the punch, the
    client's own step into a local MainSimulation beside the floor, measured 7.1e-4 rad
    RMS against 5.3e-5 with the uniform 2^-4 N m; the budget is 2e-3."""
    metrics, _, _ = run_clip(avatar, "clip:punch", Method.PLIANT)
    assert metrics["resets"] == 0 and metrics["ff_clamped_steps"] == 0
    assert metrics["fidelity_rad_rms"] <= FIDELITY_BUDGET_RAD


def test_through_the_codec_and_the_room_the_steps_cost_no_visible_fidelity(
    avatar: AvatarModel,
) -> None:
    """Through the codec and the room's own records path the figure has a floor of its
    own, with any encoding (4.2e-3 rad on the punch: the room places the avatar on the
    first record's target and pairs states by the played step), and the tracking
    client's steps add at most a tenth of the budget to it (measured 4.14e-3 against
    4.22e-3 with the uniform default)."""
    uniform = _room_fidelity(avatar, UpstreamEncoding(), 2.0)
    assert _room_fidelity(avatar, None, 2.0) <= uniform + 0.1 * FIDELITY_BUDGET_RAD
