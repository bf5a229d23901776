"""Replayed Upstream frames: encoded once, patched per bot, decoded by the server's codec
to exactly what encoding each batch afresh would have sent."""

from __future__ import annotations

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
