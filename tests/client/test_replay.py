"""Replayed Upstream frames: encoded once, patched per bot, decoded by the server's codec
to exactly what encoding each batch afresh would have sent."""

from __future__ import annotations

import itertools

import numpy as np

from pliant.client.replay import ReplayFrames, UpstreamStream
from pliant.shared.protocol import Upstream, decode, encode
from pliant.shared.protocol.upstream_encoding import UpstreamHistory


def stream(length: int = 95, nv: int = 6) -> UpstreamStream:
    t = np.arange(length)[:, None] * 0.002
    phase = np.arange(nv)[None, :]
    targets = 0.3 * np.sin(2 * np.pi * 1.5 * t + phase)
    vels = 0.3 * 2 * np.pi * 1.5 * np.cos(2 * np.pi * 1.5 * t + phase)
    torques = 20.0 * np.sin(2 * np.pi * 2.0 * t + 2 * phase)
    rel = np.tile([1.0, 0.0, 0.0, 0.0], (length, 3, 1))
    return UpstreamStream(0.002, targets, vels, torques, rel, "test")


def test_patched_frames_decode_like_batches_encoded_afresh_across_the_seam() -> None:
    s = stream()
    frames = ReplayFrames(s, batch=10)
    assert frames.period == 90  # the last 5 records are left out of the loop
    server = UpstreamHistory()  # what the server holds of the replayed stream
    fresh_client, fresh_server = UpstreamHistory(), UpstreamHistory()
    start = 1234  # the bot's own step numbering
    key = True
    sizes: dict[bool, list[int]] = {True: [], False: []}
    for k in range(25):  # phase 60: positions 6..8, the seam (a key batch), 0..8, 0..
        position = 6 + k
        rows = (np.arange(10) + 10 * position) % frames.period
        if k == 14:
            key = True  # as after the server said its stream has a hole
            fresh_client.reset()
        step = start + 10 * k
        frame = frames.frame(position, step, key)
        got = decode(frame, upstream=server)
        want_frame = encode(
            Upstream(
                step, s.targets[rows], np.ones(10), s.torques[rows], s.target_velocities[rows]
            ),
            upstream=fresh_client,
        )
        want = decode(want_frame, upstream=fresh_server)
        assert isinstance(got, Upstream) and got == want
        sizes[key or position % frames.positions == 0].append(len(frame))
        key = False
    assert max(sizes[False]) < min(sizes[True])  # the deltas were sent as deltas


def test_bots_of_one_stream_share_its_frames() -> None:
    s = stream()
    assert ReplayFrames.shared(s, 10) is ReplayFrames.shared(s, 10)
    assert ReplayFrames.shared(s, 5) is not ReplayFrames.shared(s, 10)
    assert ReplayFrames.shared(stream(), 10) is not ReplayFrames.shared(s, 10)


def test_a_bot_decodes_its_own_avatar_of_each_snapshot_and_nothing_else() -> None:
    from pliant.client.replay import own_avatar_only
    from pliant.shared.protocol import Ping, Snapshot
    from pliant.shared.protocol.messages import AvatarBodies, PlayerId
    from pliant.shared.protocol.snapshot_encoding import SnapshotHistory

    def unit(q: np.ndarray) -> np.ndarray:
        out: np.ndarray = q / np.linalg.norm(q, axis=1, keepdims=True)
        return out

    server, whole, mine = SnapshotHistory(), SnapshotHistory(), SnapshotHistory()
    keep = own_avatar_only(lambda: 2)
    for tick in range(12):  # key-coded first, then deltas over three frames
        bodies = [
            AvatarBodies(
                PlayerId(p),
                0.5 + 0.01 * np.sin(0.3 * tick + p + np.arange(15).reshape(5, 3)),
                unit(1.0 + 0.1 * np.sin(0.2 * tick + p + np.arange(20).reshape(5, 4))),
            )
            for p in (1, 2, 3)
        ]
        frame = encode(Snapshot(tick, tick / 60, bodies, full=tick == 0), snapshots=server)
        got = decode(keep(frame), snapshots=mine)
        want = decode(frame, snapshots=whole)
        assert isinstance(got, Snapshot) and isinstance(want, Snapshot)
        assert [int(b.player_id) for b in got.bodies] == [2] and got.tick == tick
        [ours] = [b for b in want.bodies if int(b.player_id) == 2]
        assert np.array_equal(got.bodies[0].positions, ours.positions)
        assert np.array_equal(got.bodies[0].quaternions, ours.quaternions)
    ping = encode(Ping(1.0))
    assert keep(ping) is ping  # other frames pass as they are
    assert own_avatar_only(lambda: None)(frame) is frame  # before its Welcome: everything


def test_a_starved_bot_skips_stale_records_with_a_key_batch_instead_of_a_burst() -> None:
    import asyncio

    from pliant.client.replay import MAX_BEHIND_S, ReplayBot

    now = [0.0]
    stalled = [False]

    async def sleep(seconds: float) -> None:
        now[0] += seconds
        if not stalled[0] and now[0] > 1.0:
            stalled[0] = True
            now[0] += 2.0  # the process got no CPU for 2 s
        await asyncio.sleep(0)

    class Link:
        def __init__(self) -> None:
            self.frames: list[bytes] = []
            self.closed = asyncio.Event()
            self.inbox: asyncio.Queue[object] = asyncio.Queue()

        async def send_frame(self, frame: bytes) -> None:
            self.frames.append(frame)
            now[0] += 1e-5

        async def send(self, msg: object) -> None:
            pass

        def congested(self) -> bool:
            return False

    s = stream(length=500)
    bot = ReplayBot("ws://unused", s, "b", clock=lambda: now[0], sleep=sleep)
    link = Link()
    asyncio.run(bot._play(link, 0, 4.0))  # type: ignore[arg-type]
    history = UpstreamHistory()
    batches = [decode(f, upstream=history) for f in link.frames]  # the stream decodes whole
    steps = [b.first_step for b in batches if isinstance(b, Upstream)]
    jumps = [b - a for a, b in itertools.pairwise(steps) if b - a != 10]
    assert len(jumps) == 1 and jumps[0] > 2.0 / 0.002 - MAX_BEHIND_S / 0.002 - 20
    assert bot.stats.skipped_steps == jumps[0] - 10
    import msgpack

    k = next(i for i in range(1, len(steps)) if steps[i] - steps[i - 1] != 10)
    assert msgpack.unpackb(link.frames[k])["delta"] is False  # a key batch after the jump
    assert msgpack.unpackb(link.frames[k + 1])["delta"] is True  # and deltas on from it
