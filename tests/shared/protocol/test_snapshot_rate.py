"""Which avatars a viewer's snapshot carries: its own always, the others in turns."""

from __future__ import annotations

import itertools

from pliant.shared.protocol.snapshot_rate import EVERY, carried


def _stream(ids: list[int], own: int | None, sequences: list[int]) -> list[tuple[bool, ...]]:
    """What a viewer is sent at each of `sequences` (the room's snapshots it was served)."""
    at: dict[int, int] = {}
    out = []
    for n in sequences:
        sent = carried(n, ids, own, at)
        at.update({p: n for p, s in zip(ids, sent, strict=True) if s})
        out.append(sent)
    return out


def test_own_avatar_every_snapshot_the_others_every_other_half_at_a_time() -> None:
    ids = [4, 7, 9, 12, 20]
    stream = _stream(ids, own=9, sequences=list(range(1, 41)))
    assert all(s[2] for s in stream)  # own: every snapshot
    assert all(stream[0])  # the first: nothing sent yet, everyone
    for i in (0, 1, 3, 4):  # then the others alternate
        assert [s[i] for s in stream[1:]] == [(n + i) % EVERY == 0 for n in range(2, 41)]
    assert {sum(s) for s in stream[1:]} == {3}  # own + 2 of the 4 others


def test_a_spectator_gets_every_avatar_every_other_snapshot() -> None:
    stream = _stream([1, 2, 3, 4], own=None, sequences=list(range(10, 30)))
    assert all(sum(s) == 2 for s in stream[1:])
    for i in range(4):
        turns = [s[i] for s in stream[1:]]
        assert all(a != b for a, b in itertools.pairwise(turns))  # alternating


def test_a_new_avatar_comes_at_once() -> None:
    assert carried(5, [1, 2], None, {1: 4}) == (False, True)  # 2 never sent: now


def test_after_skipped_snapshots_or_a_leave_no_avatar_waits_longer_than_every() -> None:
    ids = list(range(10))
    # a slow reader served irregularly: never an avatar more than EVERY room snapshots late
    served = [1, 2, 5, 6, 7, 11, 12, 13, 14, 17]
    stream = _stream(ids, own=None, sequences=served)
    for i in range(len(ids)):
        last = served[0]
        for n, s in zip(served, stream, strict=True):
            if s[i]:
                last = n
            else:
                assert n - last < EVERY
    # a leave moves the later avatars' turns: none of them skips a snapshot more
    at = {p: 10 if p % 2 == 0 else 9 for p in ids}  # sequence 10 carried the even ones
    after = carried(11, [p for p in ids if p != 3], None, at)
    sent = dict(zip([p for p in ids if p != 3], after, strict=True))
    assert all(sent[p] for p in ids if p % 2 == 1 and p != 3)  # the odd ones are due
