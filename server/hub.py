"""A room and the connections watching it, and the room-wide Bye from any thread."""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from pliant.server.reports import FailureLog, ResetReport
from pliant.server.room import Room
from pliant.shared.protocol import ServerConnection, Snapshot, State
from pliant.shared.protocol import snapshot_fanout as fanout
from pliant.shared.protocol.snapshot_fanout import View
from pliant.shared.protocol.snapshot_interest import OTHERS, views
from pliant.shared.protocol.snapshot_rate import carried

if TYPE_CHECKING:
    from pliant.server.session import Session


@dataclass
class Hub:
    """A room and the connections watching it.

    claims: join token -> the connection holding it (a token admits one at a time);
    player_tokens: player id -> the token its player joined with (a resume must show it).
    """

    room: Room
    sessions: set[Session] = field(default_factory=set)
    # (snapshot, each player's step last played as of it: Room.applied_steps)
    snapshots: asyncio.Queue[tuple[Snapshot, dict[int, int]]] = field(
        default_factory=lambda: asyncio.Queue(maxsize=8)
    )
    task: asyncio.Task[None] | None = None
    closing: set[asyncio.Future[None]] = field(default_factory=set)  # Byes under way
    claims: dict[str, Session] = field(default_factory=dict)
    player_tokens: dict[int, str | None] = field(default_factory=dict)
    resets: ResetReport = field(default_factory=ResetReport)
    failures: FailureLog = field(default_factory=FailureLog)
    # per connection, how coarsely and when it was last sent each player
    views: dict[Session, Seen] = field(default_factory=dict)
    sequence: int = 0  # snapshots of the room sent so far (snapshot_rate's turns)


@dataclass
class Seen:
    """What one connection was sent of each player: how coarsely (`coarse`, for the
    bands' hysteresis) and the room's snapshot sequence that last carried it
    (`carried_at`, for snapshot_rate's turns)."""

    coarse: dict[int, int] = field(default_factory=dict)
    carried_at: dict[int, int] = field(default_factory=dict)


@dataclass
class Viewer:
    """One connection to send a snapshot to: whose eyes (`player_id`; None for a
    spectator), whether it gets its first snapshot (`fresh`: full), what it was sent of
    each player so far (`seen`); a player's `echo`, the client step last played into its
    own avatar (Snapshot.echo)."""

    conn: ServerConnection
    player_id: int | None
    fresh: bool
    seen: Seen = field(default_factory=Seen)
    echo: int | None = None  # the client step last played into its own avatar


def encode_views(snap: Snapshot, viewers: list[Viewer], sequence: int = 0) -> list[Seen]:
    """Queue `snap`, the room's snapshot number `sequence`, on every viewer's connection:
    the avatars whose turn it is for that viewer (`snapshot_rate.carried`: its own
    always, the others every other snapshot; a `fresh` viewer all), each as coarse as its
    distance from the viewer's own root allows (`snapshot_interest.views`), and every
    avatar but the viewer's own at least `OTHERS` coarse (a spectator: all), with its own
    `echo`. Each viewer's frame is spliced from parts coded once for all
    (`snapshot_fanout`): an avatar coded alike for two streams is coded once, and the
    fields they share are packed once. A connection not OPEN gets nothing. -> per
    viewer, what it has been sent of each player. Raises what an encoding raised, after
    the other viewers' frames went out."""
    roots = np.array([b.positions[0] for b in snap.bodies]).reshape(-1, 3)  # (A, 3)
    index = {int(b.player_id): i for i, b in enumerate(snap.bodies)}
    ids = [int(b.player_id) for b in snap.bodies]
    seen: list[Seen] = []
    frames: list[View] = []
    conns: list[ServerConnection] = []
    owns = [None if v.player_id is None else index.get(v.player_id) for v in viewers]
    was = [[v.seen.coarse.get(pid) for pid in ids] for v in viewers]
    for v, coarse in zip(viewers, views(owns, roots, was, least=OTHERS), strict=True):
        full = v.fresh or snap.full
        sent = (
            (True,) * len(ids) if full else carried(sequence, ids, v.player_id, v.seen.carried_at)
        )
        seen.append(
            Seen(
                {
                    p: c if s else v.seen.coarse.get(p, c)
                    for p, c, s in zip(ids, coarse, sent, strict=True)
                },
                {
                    p: sequence if s else v.seen.carried_at[p]
                    for p, s in zip(ids, sent, strict=True)
                },
            )
        )
        if v.conn.state is State.OPEN:
            kept = tuple(c for c, s in zip(coarse, sent, strict=True) if s)
            frames.append(View(v.conn.snapshots, sent, kept, full, v.echo))
            conns.append(v.conn)
    failed: Exception | None = None
    for conn, frame in zip(conns, fanout.encode_views(snap, frames), strict=True):
        if isinstance(frame, Exception):  # this viewer's frame failed: the others go out
            failed = frame
        else:
            conn.queue_frame(frame)
    if failed is not None:
        raise failed
    return seen


def send_snapshot(hub: Hub, snap: Snapshot, echoes: dict[int, int] | None = None) -> None:
    """One snapshot to every open connection of the room (`encode_views`).

    A connection gets snapshots of ticks after its Welcome only (an older one may
    predate its own avatar), and its first one is `full`: all avatars key-coded. A
    connection still writing older frames is skipped (`Session.behind`): under overload
    it gets the newest snapshot late, never a queue of old ones. `echoes` (player id ->
    client step last played, as of `snap`): a player's connection gets its own."""
    echoes = echoes or {}
    viewers: list[Viewer] = []
    sessions: list[Session] = []
    views: dict[Session, Seen] = {}
    skipped = 0
    for s in hub.sessions:
        if not s.ready or s.welcome_tick is None or snap.tick <= s.welcome_tick:
            continue
        if s.behind():  # still writing older frames: it gets the newest one later
            s.skipped()
            skipped += 1
            if s in hub.views:
                views[s] = hub.views[s]
            continue
        own = None if s.player is None or s.spectator else int(s.player.player_id)
        echo = None if own is None else echoes.get(own)
        fresh = s.snapshots_sent == 0
        viewers.append(Viewer(s.conn, own, fresh, hub.views.get(s, Seen()), echo))
        sessions.append(s)
    try:
        sent = encode_views(snap, viewers, hub.sequence)
        views.update(zip(sessions, sent, strict=True))
    except Exception:
        hub.failures.failed(hub.room, "encoding a snapshot", time.monotonic())
    hub.views = views
    hub.sequence += 1
    for s in sessions:
        s.snapshots_sent += 1
    if skipped:
        with hub.room.metrics.lock:
            hub.room.metrics.snapshots_skipped += skipped
    for s in list(hub.sessions):
        s.flush_nowait()


NEWEST_AFTER = 3  # snapshots waiting behind the one taken (50 ms at 60 Hz): skip to the newest


def newest(hub: Hub, first: tuple[Snapshot, dict[int, int]]) -> tuple[Snapshot, dict[int, int]]:
    """`first` and whatever else waits in `hub.snapshots`, as the newest of them once
    NEWEST_AFTER or more wait behind it: a loop that fell behind the room sends the newest
    state, late, not every snapshot it missed (each 1/60 s older: the queue holds 8).
    The skipped ones' `joined` and `left` are carried over, so that no client misses a
    join or a leave."""
    snap, echoes = first
    if hub.snapshots.qsize() < NEWEST_AFTER:  # a moment's hiccup: each in turn
        return first
    joined, left = list(snap.joined), list(snap.left)
    skipped = 0
    while not hub.snapshots.empty():
        snap, echoes = hub.snapshots.get_nowait()
        joined += snap.joined
        left += snap.left
        skipped += 1
    with hub.room.metrics.lock:
        hub.room.metrics.snapshots_skipped += skipped * len(hub.sessions)
    return dataclasses.replace(snap, joined=joined, left=left), echoes


def say_bye(loop: asyncio.AbstractEventLoop, hub: Hub, reason: str) -> None:
    """From any thread: Bye to every connection of the hub (its room has closed)."""

    def bye() -> None:
        for s in list(hub.sessions):
            hub.closing.add(task := asyncio.ensure_future(s.close(reason)))
            task.add_done_callback(hub.closing.discard)

    with contextlib.suppress(RuntimeError):  # the loop is closing
        loop.call_soon_threadsafe(bye)
