"""Recording a room's snapshot stream to a file (format: pliant.shared.recording).

The room's physics thread only queues each Snapshot (and, when avatars appear, who they
are: it may read `sim` there); a writer thread of the recording's own turns them into
chunks and appends one at least every `flush_s` seconds, written through to the OS and
fsync'ed, so a process killed with SIGKILL loses at most the last `flush_s` of motion.
"""

from __future__ import annotations

import logging
import os
import queue
import re
import secrets
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pliant.server.room import Room
from pliant.shared.errors import ConfigError
from pliant.shared.protocol import Snapshot
from pliant.shared.recording import (
    MAGIC,
    Frame,
    PlayerInfo,
    frames_chunk,
    meta_chunk,
    players_chunk,
)

log = logging.getLogger("pliant.recording")

FLUSH_S = 0.5  # [s] the longest a snapshot waits in memory before it is on disk
RECORDINGS_ENV = "PLIANT_RECORDINGS_DIR"
NAME_PATTERN = re.compile(r"^[A-Za-z0-9_-]{1,64}$")
SUFFIX = ".plrec"


@dataclass(frozen=True)
class RecordingSummary:
    """What a recording wrote: frames, chunks, bytes, its file, whether it still runs."""

    id: str
    room: str
    file: str
    frames: int
    chunks: int
    bytes: int
    running: bool

    def to_dict(self) -> dict[str, Any]:
        return dict(self.__dict__)


_Item = Snapshot | list[PlayerInfo]


class Recorder:
    """One recording of one room into `path` (created; an existing file is an error)."""

    def __init__(
        self,
        room: Room,
        path: Path,
        rec_id: str = "",
        *,
        flush_s: float = FLUSH_S,
        wall: Callable[[], float] = time.time,
    ) -> None:
        if not 0.0 < flush_s <= 1.0:
            raise ConfigError(f"flush_s = {flush_s} must be in (0, 1] s")
        self.room = room
        self.path = path
        self.id = rec_id or path.stem
        self.flush_s = flush_s
        self._wall = wall
        self._queue: queue.SimpleQueue[_Item | None] = queue.SimpleQueue()
        self._known: frozenset[int] = frozenset()
        self._remove: Callable[[], None] | None = None
        self._thread: threading.Thread | None = None
        self._fd = -1
        self.frames = 0
        self.chunks = 0
        self.bytes = 0
        self.error: BaseException | None = None

    def start(self) -> Recorder:
        try:
            self._fd = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_APPEND, 0o644)
        except OSError as e:
            raise ConfigError(f"cannot create the recording {self.path}: {e.strerror}") from None
        cfg = self.room.config
        head = meta_chunk(
            self.room.name, self.room.scene.name, cfg.timestep, cfg.snapshot_rate, self._wall()
        )
        self._write(MAGIC + head)
        self.chunks += 1
        self._thread = threading.Thread(target=self._run, name=f"record-{self.id}", daemon=True)
        self._thread.start()
        self._remove = self.room.on_snapshot(self._on_snapshot)
        log.info("room %r: recording %s to %s", self.room.name, self.id, self.path)
        return self

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def stop(self) -> RecordingSummary:
        """Stop listening, write what is queued, close the file (idempotent)."""
        if self._remove is not None:
            self._remove()
            self._remove = None
        if self._thread is not None:
            self._queue.put(None)
            self._thread.join(timeout=10.0)
            self._thread = None
        if self._fd >= 0:
            os.close(self._fd)
            self._fd = -1
        return self.summary()

    def summary(self) -> RecordingSummary:
        return RecordingSummary(
            self.id, self.room.name, str(self.path), self.frames, self.chunks, self.bytes,
            self.running,
        )  # fmt: skip

    # --- the physics thread: queue only -------------------------------------------

    def _on_snapshot(self, snap: Snapshot) -> None:
        ids = frozenset(int(b.player_id) for b in snap.bodies)
        if not ids <= self._known:
            new = ids - self._known
            self._queue.put(self._roster(new))
            self._known = ids
        elif len(ids) != len(self._known):
            self._known = ids  # someone left: a rejoin under the same id is told again
        self._queue.put(snap)

    def _roster(self, ids: frozenset[int]) -> list[PlayerInfo]:
        out = []
        for entry in self.room.sim.entries:  # on the physics thread: it owns `sim`
            if entry.player_id not in ids:
                continue
            p = self.room.players.get(entry.player_id)
            pl = entry.placement
            out.append(
                PlayerInfo(
                    entry.player_id,
                    p.name if p is not None else f"player {entry.player_id}",
                    entry.avatar.description.to_dict(),
                    (pl.x, pl.y, pl.yaw),
                    entry.avatar.bodies,
                )
            )
        return out

    # --- the writer thread ------------------------------------------------------

    def _write(self, data: bytes) -> None:
        view = memoryview(data)
        while view:
            n = os.write(self._fd, view)
            view = view[n:]
        os.fsync(self._fd)
        self.bytes += len(data)

    def _run(self) -> None:
        frames: list[Frame] = []
        players: list[PlayerInfo] = []
        due = time.monotonic() + self.flush_s
        done = False
        try:
            while not done:
                try:
                    item = self._queue.get(timeout=max(due - time.monotonic(), 0.0))
                except queue.Empty:
                    item = ...  # type: ignore[assignment]
                if item is None:
                    done = True
                elif isinstance(item, list):
                    players += item
                elif isinstance(item, Snapshot):
                    frames.append(_frame(item))
                if done or time.monotonic() >= due:
                    self._flush(players, frames)
                    players, frames = [], []
                    due = time.monotonic() + self.flush_s
        except BaseException as e:  # a full disk: say so, stop recording, keep the room
            self.error = e
            log.exception("room %r: recording %s stopped", self.room.name, self.id)
            if self._remove is not None:
                self._remove()

    def _flush(self, players: list[PlayerInfo], frames: list[Frame]) -> None:
        data = b""
        if players:
            data += players_chunk(players)
            self.chunks += 1
        if frames:
            data += frames_chunk(frames)
            self.chunks += 1
        if data:
            self._write(data)
            self.frames += len(frames)


def _frame(snap: Snapshot) -> Frame:
    return Frame(
        snap.tick,
        snap.server_time,
        {int(b.player_id): (b.positions, b.quaternions) for b in snap.bodies},
        {p.name: (p.position, p.quaternion) for p in snap.props},
    )


class Recordings:
    """The server's recordings, by id, written under `directory`."""

    def __init__(self, directory: Path | None = None, environ: dict[str, str] | None = None):
        env = os.environ if environ is None else environ
        self.directory = directory or Path(env.get(RECORDINGS_ENV, "recordings"))
        self.active: dict[str, Recorder] = {}
        self.done: dict[str, RecordingSummary] = {}

    def start(self, room: Room, name: str | None = None) -> Recorder:
        """Record `room` into `directory/name.plrec` (default: room, UTC time, a nonce)."""
        if name is not None and not NAME_PATTERN.match(name):
            raise ConfigError(f"recording name {name!r}: 1 to 64 of A-Z a-z 0-9 _ -")
        if name is None:
            stamp = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime())
            name = f"{room.name}-{stamp}-{secrets.token_hex(3)}"
        if name in self.active or name in self.done:
            raise ConfigError(f"a recording {name!r} exists already")
        self.directory.mkdir(parents=True, exist_ok=True)
        rec = Recorder(room, self.directory / f"{name}{SUFFIX}", name).start()
        self.active[name] = rec
        return rec

    def stop(self, rec_id: str) -> RecordingSummary | None:
        rec = self.active.pop(rec_id, None)
        if rec is None:
            return None
        summary = rec.stop()
        self.done[rec_id] = summary
        return summary

    def of_room(self, room: str) -> list[RecordingSummary]:
        live = [r.summary() for r in self.active.values() if r.room.name == room]
        return live + [s for s in self.done.values() if s.room == room]

    def stop_all(self) -> None:
        for rec_id in list(self.active):
            self.stop(rec_id)
