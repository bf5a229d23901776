"""Spliced Snapshot frames (shared/protocol/snapshot_fanout.py): each view's frame is the
frame `codec.encode` writes for that viewer's Snapshot against its own history, byte for
byte, and leaves the history as `encode` would; a view whose frame fails fails alone."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from pliant.shared.errors import ProtocolError
from pliant.shared.protocol import (
    AvatarBodies,
    ContactEvent,
    PlayerId,
    PropPose,
    Snapshot,
    SnapshotEncoding,
)
from pliant.shared.protocol.bandwidth import lively_dancers
from pliant.shared.protocol.codec import decode, encode
from pliant.shared.protocol.snapshot_encoding import SnapshotHistory
from pliant.shared.protocol.snapshot_fanout import View, encode_views

A = 6  # avatars


def _room(t: int, pos: np.ndarray, quat: np.ndarray, **fields: object) -> Snapshot:
    """The room's snapshot at t: all avatars, two props, a contact on every other one."""
    bodies = [AvatarBodies(PlayerId(10 + a), pos[t, a], quat[t, a]) for a in range(A)]
    props = [
        PropPose("cube", np.array([0.5, 0.2, 0.1 * t]), np.array([1.0, 0.0, 0.0, 0.0])),
        PropPose("ball", np.array([-1.0, 2.0, 0.3]), np.array([0.0, 1.0, 0.0, 0.0])),
    ]
    contacts = [ContactEvent(PlayerId(11), 3, 12.5, (0.1, 0.2, 0.3))] if t % 2 else []
    return Snapshot(t, t / 60.0, bodies, props, contacts, **fields)  # type: ignore[arg-type]


def _reference(room: Snapshot, view: View, history: SnapshotHistory) -> bytes:
    """What `codec.encode` writes for this view's Snapshot, against `history`."""
    bodies = [b for b, s in zip(room.bodies, view.sent, strict=True) if s]
    message = dataclasses.replace(
        room, bodies=bodies, coarse=view.coarse, full=view.full, echo=view.echo
    )
    return encode(message, snapshots=history)


def test_every_view_gets_the_frame_encode_writes_for_it() -> None:
    """Twelve viewers over 40 snapshots: players (an echo) and spectators (none), each
    carrying its own subset of the avatars at its own coarseness; some join late (a full
    first frame) or have their stream restarted; joins and leaves, props, contacts."""
    pos, quat = lively_dancers(A, seconds=40 / 60)
    rng = np.random.default_rng(11)
    histories = [SnapshotHistory() for _ in range(12)]
    mirrors = [SnapshotHistory() for _ in range(12)]  # the same streams, via encode
    decoders = [SnapshotHistory() for _ in range(12)]  # the receiving ends
    started = [False] * 12
    for t in range(pos.shape[0]):
        fields: dict[str, object] = {}
        if t == 5:
            fields["joined"] = [PlayerId(12)]
        if t == 9:
            fields["left"] = [PlayerId(99)]
        room = _room(t, pos, quat, **fields)
        views = []
        for v in range(12):
            fresh = not started[v] and t >= v  # viewer v joins at snapshot v
            if t < v:
                continue
            if t == 20 and v == 3:  # its stream starts over
                fresh = True
            sent = tuple(bool(x) for x in (rng.random(A) < 0.6)) if not fresh else (True,) * A
            coarse = tuple(int(c) for c in rng.integers(0, 2, sum(sent)) + (v % 3))
            coarse = tuple(min(c, 3) for c in coarse)
            echo = None if v >= 9 else 1000 * v + t
            views.append((v, View(histories[v], sent, coarse, fresh, echo)))
            started[v] = True
        want = {v: _reference(room, view, mirrors[v]) for v, view in views}
        got = encode_views(room, [view for _, view in views])
        for (v, view), frame in zip(views, got, strict=True):
            assert frame == want[v], f"viewer {v} at snapshot {t}"
            assert histories[v].signature() == mirrors[v].signature()
            assert isinstance(frame, bytes)
            message = decode(frame, snapshots=decoders[v])
            assert isinstance(message, Snapshot)
            assert message.echo == view.echo and message.full == view.full


def test_a_view_that_cannot_be_framed_fails_alone() -> None:
    """An echo beyond the protocol's range, and an avatar out of the encodable range:
    the views that hold one get the error and keep their history; the others their
    frames."""
    pos, quat = lively_dancers(A, seconds=0.1)
    pos = pos.copy()
    pos[0, 2, 0, 0] = 1e9  # avatar 12's root, 1e6 km away
    room = _room(0, pos, quat)
    histories = [SnapshotHistory() for _ in range(4)]
    without_12 = (True, True, False, True, True, True)
    views = [
        View(histories[0], (True,) * A, (0,) * A, True, 5),  # carries 12: fails
        View(histories[1], without_12, (1,) * 5, False, 2**60),  # its echo: fails
        View(histories[2], without_12, (1,) * 5, False, 7),
        View(histories[3], without_12, (0,) * 5, False, None),
    ]
    got = encode_views(room, views)
    assert isinstance(got[0], ProtocolError) and isinstance(got[1], ProtocolError)
    assert histories[0].players() == histories[1].players() == []
    for view, frame in zip(views[2:], got[2:], strict=True):
        assert frame == _reference(room, view, SnapshotHistory())
        assert view.history.players() == [10, 11, 13, 14, 15]


@pytest.mark.parametrize("encoding", [SnapshotEncoding(), SnapshotEncoding(12, 13)])
def test_a_snapshot_without_avatars_or_with_another_encoding_frames_alike(
    encoding: SnapshotEncoding,
) -> None:
    pos, quat = lively_dancers(A, seconds=0.1)
    room = dataclasses.replace(_room(1, pos, quat), encoding=encoding)
    views = [View(SnapshotHistory(), (False,) * A, (), False, 3)]
    views.append(View(SnapshotHistory(), (True,) * A, (2,) * A, False, None))
    for view, frame in zip(views, encode_views(room, views), strict=True):
        assert frame == _reference(room, view, SnapshotHistory())
