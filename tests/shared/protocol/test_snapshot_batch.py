"""The batched avatar coder (shared/protocol/snapshot_batch.py) writes exactly the bytes of
`encode_avatar` one by one: every mode and depth of history, every coarseness, masked
and plain blocks, wild jumps (key frames), one-body avatars, mixed body counts, and the
same error for a body out of range."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pliant.shared.errors import ProtocolError
from pliant.shared.protocol import masked
from pliant.shared.protocol.bandwidth import lively_dancers
from pliant.shared.protocol.snapshot_batch import ALONE, AvatarJob, encode_avatars
from pliant.shared.protocol.snapshot_encoding import (
    KEY,
    Frame,
    SnapshotEncoding,
    encode_avatar,
)

ENC = SnapshotEncoding()


def _one_by_one(
    jobs: list[AvatarJob], enc: SnapshotEncoding = ENC
) -> list[tuple[int, bytes, Frame]]:
    return [encode_avatar(j.positions, j.quaternions, enc, j.previous, j.coarse) for j in jobs]


def _same(jobs: list[AvatarJob], enc: SnapshotEncoding = ENC) -> list[tuple[int, bytes, Frame]]:
    """Assert that the batch codes every job as encode_avatar does; -> the codings."""
    want = _one_by_one(jobs, enc)
    got = encode_avatars(jobs, enc)
    assert len(got) == len(want)
    for i, ((wm, wp, wf), (gm, gp, gf)) in enumerate(zip(want, got, strict=True)):
        assert (gm, gp) == (wm, wp), f"job {i}: mode {gm} vs {wm}, {len(gp)} vs {len(wp)} bytes"
        assert gf.key == wf.key and gf.coarse == wf.coarse, f"job {i}: another frame"
        for name in ("positions", "quaternions", "values"):
            assert np.array_equal(getattr(gf, name), getattr(wf, name)), f"job {i}: {name}"
            assert getattr(gf, name).shape == getattr(wf, name).shape
    return got


def test_a_stream_of_dancers_codes_alike_at_every_coarseness_and_history() -> None:
    """Eight dancers, each at coarseness 0..3, their histories grown from nothing to
    three frames, some cut back to none (a band change), one at rest (masked blocks) and
    one jumping 50 m every tenth snapshot (every extrapolation wild: a key frame)."""
    pos, quat = lively_dancers(8, seconds=1.0)
    history: dict[tuple[int, int], list[Frame]] = {}
    rng = np.random.default_rng(7)
    modes: set[int] = set()
    forms: set[bool] = set()
    for t in range(pos.shape[0]):
        jobs = []
        for a in range(8):
            for c in range(4):
                previous = history.get((a, c), [])
                if rng.random() < 0.05:
                    previous = []
                p, q = pos[t, a].copy(), quat[t, a].copy()
                if a == 7:  # at rest: only the root moves
                    p[1:], q[1:] = pos[0, a, 1:], quat[0, a, 1:]
                if a == 6 and t % 10 == 0:
                    p += 50.0
                jobs.append(AvatarJob(p, q, previous, c))
        coded = _same(jobs)
        for i, (mode, payload, frame) in enumerate(coded):
            key = (i // 4, i % 4)
            history[key] = [*history.get(key, [])[-2:], frame]
            modes.add(mode)
            forms.add(payload[0] == masked.MARKER)
    assert modes == {0, 1, 2, 3}  # every branch of the mode choice was taken
    assert forms == {True, False}  # and both forms of block


@settings(max_examples=60, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    nb=st.sampled_from([1, 2, 5, 22]),
    count=st.integers(ALONE + 1, 12),
    scale=st.sampled_from([1e-4, 1e-2, 1.0, 100.0]),
)
def test_random_avatars_and_histories_code_alike(
    seed: int, nb: int, count: int, scale: float
) -> None:
    """Random poses against random histories of 0..3 frames, from the same pose (zero
    residuals: masked) to far away (wild)."""
    rng = np.random.default_rng(seed)
    jobs = []
    for _ in range(count):
        c = int(rng.integers(0, 4))
        base = rng.normal(0, 2, (nb, 3))
        frames: list[Frame] = []
        for _ in range(int(rng.integers(0, 4))):
            p = base + rng.normal(0, scale, (nb, 3)) * (rng.random((nb, 1)) < 0.5)
            q = rng.normal(0, 1, (nb, 4))
            frames.append(encode_avatar(p, q / np.linalg.norm(q, axis=1)[:, None], ENC, [], c)[2])
        q = rng.normal(0, 1, (nb, 4))
        positions = base + rng.normal(0, scale, (nb, 3)) * (rng.random((nb, 1)) < 0.5)
        jobs.append(AvatarJob(positions, q / np.linalg.norm(q, axis=1)[:, None], frames, c))
    _same(jobs)


def test_avatars_of_several_sizes_and_another_encoding_code_alike() -> None:
    rng = np.random.default_rng(3)
    enc = SnapshotEncoding(position_bits=14, quaternion_bits=13)
    jobs = []
    for nb in (1, 22, 3, 22, 1, 3, 22, 1, 3):
        q = rng.normal(0, 1, (nb, 4))
        jobs.append(AvatarJob(rng.normal(0, 1, (nb, 3)), q, [], int(rng.integers(0, 4))))
    coded = _same(jobs, enc)
    assert all(mode == KEY for mode, _, _ in coded)


def test_a_body_out_of_range_raises_what_encode_avatar_raises() -> None:
    rng = np.random.default_rng(5)
    jobs = [
        AvatarJob(rng.normal(0, 1, (22, 3)), rng.normal(0, 1, (22, 4)), [], 0) for _ in range(5)
    ]
    jobs[3].positions[4, 1] = 1e9
    with pytest.raises(ProtocolError) as alone:
        _one_by_one(jobs)
    with pytest.raises(ProtocolError) as together:
        encode_avatars(jobs, ENC)
    assert (together.value.code, together.value.detail) == (alone.value.code, alone.value.detail)
