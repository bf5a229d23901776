"""One snapshot as every viewer's own frame, spliced from parts coded once.

Each viewer of a room gets its own Snapshot frame: its `echo`, the avatars whose turn it
is (`snapshot_rate`), each as coarse as its view allows (`snapshot_interest`), coded
against its own stream's history. Encoded one by one (`codec.encode`), 16 players cost
16 Snapshot messages validated and msgpack-packed whole, and the avatars' codings
(shared through an AvatarCache) one numpy pass each.

Here the frame is what msgpack would write for that Snapshot, byte for byte, but built
from parts: its map header, the fields every viewer shares (`t`, `v`, `tick`,
`server_time` before the viewer's own `echo` and `full`; `props`, `contacts`, `joined`,
`left` after the bodies) packed once, and each avatar entry `[player_id, nb, mode, bin(,
coarse)]` packed once per coding, the codings of the whole snapshot made in one batch
(`snapshot_batch.encode_avatars`). The wire is the protocol's (docs/protocol.md,
"Snapshot"): a client cannot tell the two apart (tests/shared/protocol/
test_snapshot_fanout.py compares them with `codec.encode`).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from types import SimpleNamespace
from typing import NamedTuple

import msgpack

from pliant.shared.errors import ProtocolError
from pliant.shared.protocol import snapshot_encoding as snap
from pliant.shared.protocol.checks import check_int
from pliant.shared.protocol.codec import MAX_MESSAGE_BYTES
from pliant.shared.protocol.codes import ErrorCode
from pliant.shared.protocol.messages import MAX_STEP, PROTOCOL_VERSION, Snapshot
from pliant.shared.protocol.snapshot_batch import AvatarJob, Coded, encode_avatars
from pliant.shared.protocol.snapshot_fields import encode_snapshot


class View(NamedTuple):
    """One viewer's variant of a snapshot: the stream's history (committed when its frame
    is made), which of the snapshot's avatars it carries (`sent`, one per avatar) and
    how coarse each carried one is (`coarse`, one per True of `sent`), whether it is
    `full`, and its `echo` (None: omitted)."""

    history: snap.SnapshotHistory
    sent: tuple[bool, ...]
    coarse: tuple[int, ...]
    full: bool
    echo: int | None


_PACK = msgpack.Packer(use_bin_type=True)
_BODIES = _PACK.pack("bodies")
_ECHO = _PACK.pack("echo")
_FULL = _PACK.pack("full") + _PACK.pack(True)
_SHARED_HEAD = ("t", "v", "tick", "server_time")  # before echo and full, in this order
_FIELDS = dataclasses.fields(Snapshot)


def _pairs(wire: dict[str, object]) -> bytes:
    return b"".join(_PACK.pack(k) + _PACK.pack(v) for k, v in wire.items())


def encode_views(message: Snapshot, views: Sequence[View]) -> list[bytes | ProtocolError]:
    """Per view, its frame of `message` (the room's snapshot: all avatars, no echo, not
    full), as `codec.encode` writes that viewer's Snapshot against its history, and the
    history then records it; or, for a view whose frame cannot be made, the error (its
    history unchanged)."""
    # the fields every viewer shares, as encode_snapshot writes them (no avatars)
    wire: dict[str, object] = {"t": "Snapshot", "v": PROTOCOL_VERSION}
    shared = SimpleNamespace(**{f.name: getattr(message, f.name) for f in _FIELDS})
    shared.bodies, shared.coarse, shared.echo = (), (), None  # checked already: no replace
    encode_snapshot(shared, wire, None)
    del wire["bodies"]
    wire.pop("full", None)  # each view says whether it is full
    head = _pairs({k: wire.pop(k) for k in _SHARED_HEAD})
    encoding = _pairs({"encoding": wire.pop("encoding")}) if "encoding" in wire else b""
    tail, tail_keys = _pairs(wire), len(wire)
    enc = message.encoding
    # every avatar coding the views need, each once: (player, coarse, history) -> job
    jobs: list[AvatarJob] = []
    entries: list[tuple[int, int, int]] = []  # per job: (player id, nb, coarse)
    index: dict[tuple[object, ...], int] = {}
    plans: list[list[int]] = []
    for view in views:
        plan = []
        carried = [b for b, s in zip(message.bodies, view.sent, strict=True) if s]
        for b, c in zip(carried, view.coarse, strict=True):
            nb = b.positions.shape[0]
            previous = [] if view.full else view.history.previous(b.player_id, enc, nb, c)
            key = (b.player_id, c, tuple(f.key for f in previous))
            i = index.get(key)
            if i is None:
                i = index[key] = len(jobs)
                jobs.append(AvatarJob(b.positions, b.quaternions, previous, c))
                entries.append((int(b.player_id), nb, c))
            plan.append(i)
        plans.append(plan)
    coded = _code(jobs, enc)
    packed: list[bytes | ProtocolError] = []
    for (pid, nb, c), done in zip(entries, coded, strict=True):
        if isinstance(done, ProtocolError):
            packed.append(done)
        else:
            mode, payload, _ = done
            packed.append(
                _PACK.pack([pid, nb, mode, payload, c] if c else [pid, nb, mode, payload])
            )
    out: list[bytes | ProtocolError] = []
    for view, plan in zip(views, plans, strict=True):
        failed = next((p for i in plan if isinstance(p := packed[i], ProtocolError)), None)
        if failed is None and view.echo is not None:
            try:
                check_int(view.echo, "Snapshot.echo", 0, MAX_STEP)
            except ProtocolError as e:
                failed = e
        if failed is not None:
            out.append(failed)
            continue
        keys = len(_SHARED_HEAD) + (view.echo is not None) + view.full + bool(encoding) + 1
        parts = [_PACK.pack_map_header(keys + tail_keys), head]
        if view.echo is not None:
            parts += [_ECHO, _PACK.pack(view.echo)]
        if view.full:
            parts.append(_FULL)
        parts += [encoding, _BODIES, _PACK.pack_array_header(len(plan))]
        parts += [p for i in plan if isinstance(p := packed[i], bytes)]  # none failed here
        parts.append(tail)
        frame = b"".join(parts)
        if len(frame) > MAX_MESSAGE_BYTES:
            out.append(
                ProtocolError(
                    ErrorCode.TOO_LARGE, f"Snapshot is {len(frame)} bytes, max {MAX_MESSAGE_BYTES}"
                )
            )
            continue
        frames = {}
        for i in plan:
            c_done = coded[i]
            assert not isinstance(c_done, ProtocolError)
            frames[entries[i][0]] = c_done[2]
        view.history.commit(enc, view.full, frames, tuple(message.left))
        out.append(frame)
    return out


def _code(jobs: list[AvatarJob], enc: snap.SnapshotEncoding) -> list[Coded | ProtocolError]:
    """Every job's coding in one batch; should one fail, each alone, its error in its place."""
    try:
        return list(encode_avatars(jobs, enc))
    except ProtocolError:
        pass
    out: list[Coded | ProtocolError] = []
    for j in jobs:
        try:
            out.append(snap.encode_avatar(j.positions, j.quaternions, enc, j.previous, j.coarse))
        except ProtocolError as e:
            out.append(e)
    return out
