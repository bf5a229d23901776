"""Replaying bots: players that send a recorded Upstream stream, with no simulation of their own.

`record_stream` runs a performer's pipeline once (motion source, targets, the PLIANT
tracking simulation) and keeps every record: targets, target velocities, torques, and the
tracking simulation's body rotations relative to their parents (what the room's snapshot
should show of that step). A `ReplayBot` then loops over those records in real time, as
many bots as the machine holds beside the server, and measures, from what crosses the
wire: snapshot arrivals and gaps, Errors, reconnects, its latency (the time from
sending a record to the arrival of the snapshot that shows its avatar in that step) and
its fidelity (the mean angle [rad] between the snapshot's relative body rotations and the
recorded ones of the step it shows).

A replaying bot costs the load process almost nothing per batch: a stream's batches are
encoded once (`ReplayFrames`, shared by every bot that replays that stream), as a loop
that starts at record 0 (the seam, where the motion jumps back, is a key batch), each
position both key-coded (the first batch of a connection, or after the server said its
stream has a hole) and delta-coded against the position before it. What differs per bot,
its `first_step`, is patched into the frame's msgpack map without re-encoding. Of each
Snapshot a bot decodes only its own avatar (`own_avatar_only`): what it measures is in
it, and decoding all N avatars in each of N bots would grow with N squared.

Which of its steps a snapshot shows the server says: `Snapshot.echo`, the client step of
the record last played into the receiving player's own avatar (protocol v2), as `pliant
bench room` reads it. Latency is the snapshot's arrival minus when the batch holding that
step was sent; fidelity compares the snapshot's relative body rotations (placement-free)
with the recorded ones of that step. (These bots once found the step by aligning poses
over a window of 24 snapshots, which at the soak's 5.6 snapshots a second spanned more
than the 1.5 s of steps it searched: no latency after the first half minute.) Both are
sampled at most every SAMPLE_S, so a long soak of many bots keeps its memory.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import time
import weakref
from collections.abc import Awaitable, Callable
from dataclasses import dataclass, field
from pathlib import Path

import msgpack
import numpy as np
import numpy.typing as npt

from pliant.client.driver import MethodDriver
from pliant.client.motion.quat_batch import qconj, qmul, qnormalize
from pliant.client.net import ConnectionRefused, Link, ServerGone
from pliant.client.sources import make_source
from pliant.shared.avatar import TIMESTEP, AvatarDescription, build_avatar
from pliant.shared.config import Method
from pliant.shared.errors import ConfigError
from pliant.shared.protocol import Bye, Error, Hello, Ping, Pong, Snapshot, Upstream, encode
from pliant.shared.protocol.connection import breaks_stream
from pliant.shared.protocol.upstream_encoding import UpstreamEncoding, UpstreamHistory
from pliant.shared.skeleton import BONE_PARENTS

Array = npt.NDArray[np.float64]
Clock = Callable[[], float]

KEEP_SENT_S = 60.0  # [s] how long a batch's send time is kept for the echo to name it
SAMPLE_S = 0.1  # [s] latency and fidelity are taken from one snapshot per this interval
JOIN_TIMEOUT_S = 120.0  # [s] a join (the room compiles the avatar in) may take this long
GAP_FACTOR = 3.0  # a gap: snapshots further apart than this many snapshot periods
#: A bot further behind its schedule than this (its process was starved) skips the
#: records that are stale by now, as a live performer's client would, and goes on from
#: the newest with a key batch: its catch-up burst stays within the server's frame burst
#: (`Limits.frame_burst`, 1 s of frames) and the server's jitter buffer gets no old records.
#: A bot whose socket is full (`Link.congested`: the server reads slower than it sends)
#: skips the batch due, too: the socket's buffers are small, and no queue of old batches
#: builds up in them.
MAX_BEHIND_S = 0.5


def _parents(bodies: tuple[str, ...]) -> tuple[Array, Array]:
    """Indices of the non-root bodies and of their parents, in `bodies` order."""
    index = {b: i for i, b in enumerate(bodies)}
    kids = [i for i, b in enumerate(bodies) if BONE_PARENTS[b] is not None]
    parents = [index[str(BONE_PARENTS[bodies[i]])] for i in kids]
    return np.array(kids), np.array(parents)


def relative_rotations(quats: Array, bodies: tuple[str, ...]) -> Array:
    """(..., nb - 1, 4) each non-root body's rotation relative to its parent (placement-free)
    from world rotations (..., nb, 4)."""
    kids, parents = _parents(bodies)
    q = qnormalize(quats)
    out: Array = qmul(qconj(q[..., parents, :]), q[..., kids, :])
    return out


def _finite(snap: Snapshot) -> bool:
    """Whether every pose in the snapshot is finite."""
    return all(
        np.isfinite(b.positions).all() and np.isfinite(b.quaternions).all() for b in snap.bodies
    ) and all(np.isfinite(p.position).all() and np.isfinite(p.quaternion).all() for p in snap.props)


@dataclass(frozen=True, eq=False)
class UpstreamStream:
    """One performer's records at `timestep` [s]: targets, target_velocities, torques
    (L, nv), and the tracking simulation's relative body rotations after each (L, nb-1, 4)."""

    timestep: float
    targets: Array
    target_velocities: Array
    torques: Array
    relative: Array
    motion: str = ""
    encoding: UpstreamEncoding = field(default_factory=UpstreamEncoding)  # its grids

    @property
    def length(self) -> int:
        return int(self.targets.shape[0])

    def save(self, path: Path) -> None:
        np.savez_compressed(
            path,
            timestep=self.timestep,
            targets=self.targets,
            target_velocities=self.target_velocities,
            torques=self.torques,
            relative=self.relative,
            motion=self.motion,
        )

    @classmethod
    def load(cls, path: Path) -> UpstreamStream:
        with np.load(path) as z:
            return cls(
                float(z["timestep"]),
                z["targets"],
                z["target_velocities"],
                z["torques"],
                z["relative"],
                str(z["motion"]),
            )


def record_stream(
    motion: str = "clip:punch", seconds: float | None = None, timestep: float = TIMESTEP
) -> UpstreamStream:
    """Run the performer's pipeline over `seconds` of `motion` (default: one loop of it)."""
    avatar = build_avatar()
    source = make_source(motion, avatar)
    seconds = source.duration if seconds is None else seconds
    if not 0.1 <= seconds <= 60.0:
        raise ConfigError(f"a recorded stream lasts 0.1 to 60 s, not {seconds}")
    n = round(seconds / timestep)
    # the client's own step (client/driver.py): the numbers a real player would send
    drv = MethodDriver(avatar, Method.PLIANT, source, timestep, use_target_velocity=True)
    assert drv.tracker is not None
    nv = avatar.nv
    targets, vels, torques = np.empty((n, nv)), np.empty((n, nv)), np.empty((n, nv))
    world = np.empty((n, len(avatar.bodies), 4))
    data = drv.tracker.tracking.data
    for k in range(n):
        cmd = drv.next()
        assert cmd.torque is not None
        targets[k], vels[k], torques[k] = cmd.target, cmd.target_velocity, cmd.torque
        world[k] = data.xquat[1 : 1 + len(avatar.bodies)]
    rel = relative_rotations(world, avatar.bodies)
    return UpstreamStream(timestep, targets, vels, torques, rel, motion, drv.encoding)


def _first_step_prefix(frame: bytes) -> bytes:
    """The frame's msgpack map re-packed with `first_step` last, without its value: the
    prefix to which a batch's own first step is appended (`packb(step)`). Its Rice blocks
    are copied as they are; a map's order means nothing to a decoder."""
    wire = msgpack.unpackb(frame, raw=False)
    del wire["first_step"]
    packer = msgpack.Packer(use_bin_type=True)
    parts = [packer.pack_map_header(len(wire) + 1)]
    for key, value in wire.items():
        parts += [packer.pack(key), packer.pack(value)]
    parts.append(packer.pack("first_step"))
    return b"".join(parts)


class ReplayFrames:
    """A stream's Upstream batches of `batch` records, encoded once: loop position j holds
    records j*batch .. j*batch + batch - 1 (the last `length % batch` records are left
    out), both key-coded and (j >= 1) delta-coded against position j - 1; position 0, the
    seam, is always key-coded. `frame(position, step, key)` -> the bytes to send."""

    def __init__(self, stream: UpstreamStream, batch: int) -> None:
        if not 1 <= batch <= stream.length:
            raise ConfigError(f"a batch of 1 to {stream.length} records, not {batch}")
        self.batch = batch
        self.positions = stream.length // batch
        self.period = self.positions * batch  # records in one loop
        ones = np.ones(batch)
        history = UpstreamHistory()
        self._key: list[bytes] = []
        self._delta: list[bytes] = []
        for j in range(self.positions):
            rows = slice(j * batch, (j + 1) * batch)
            msg = Upstream(
                j * batch,
                stream.targets[rows],
                ones,
                torques=stream.torques[rows],
                target_velocities=stream.target_velocities[rows],
                encoding=stream.encoding,
            )
            self._key.append(_first_step_prefix(encode(msg)))
            if j == 0:
                history.reset()  # the seam: key-coded, and the loop's stream starts here
            self._delta.append(_first_step_prefix(encode(msg, upstream=history)))

    @classmethod
    def shared(cls, stream: UpstreamStream, batch: int) -> ReplayFrames:
        """The frames of `stream` in batches of `batch`, made once while the stream lives:
        the bots of one `pliant load` replay one stream and share its frames."""
        by_batch = _SHARED.setdefault(stream, {})
        if batch not in by_batch:
            by_batch[batch] = cls(stream, batch)
        return by_batch[batch]

    def frame(self, position: int, step: int, key: bool) -> bytes:
        """The batch at loop `position` numbered from `step`; `key`: key-coded even where
        it could continue the previous position."""
        j = position % self.positions
        prefix = self._key[j] if key or j == 0 else self._delta[j]
        out: bytes = prefix + msgpack.packb(step)
        return out


_SNAPSHOT_TYPE = msgpack.packb("Snapshot")


def own_avatar_only(player_id: Callable[[], int | None]) -> Callable[[bytes], bytes]:
    """A `Link` inbound filter: a Snapshot frame keeps only the avatar of `player_id()`
    (every avatar while that is None), other frames pass as they are. The avatars left
    out are never decoded, so their delta histories are not needed; the one kept is
    decoded against its own (histories are per player)."""

    def keep(frame: bytes) -> bytes:
        if _SNAPSHOT_TYPE not in frame[:16]:  # the encoder writes `t` first
            return frame
        pid = player_id()
        if pid is None:
            return frame
        try:
            wire = msgpack.unpackb(frame, raw=False)
            wire["bodies"] = [b for b in wire["bodies"] if b[0] == pid]
        except Exception:  # not ours to judge: the decoder says what is wrong with it
            return frame
        out: bytes = msgpack.packb(wire, use_bin_type=True)
        return out

    return keep


_SHARED: weakref.WeakKeyDictionary[UpstreamStream, dict[int, ReplayFrames]] = (
    weakref.WeakKeyDictionary()
)


@dataclass
class ReplayStats:
    """What a replaying bot measured; times on its clock [s]."""

    name: str
    player_id: int | None = None
    started_at: float | None = None  # when it first connected
    joined_at: float | None = None  # its first Welcome
    batches: int = 0
    snapshots: int = 0
    snapshot_times: list[float] = field(default_factory=list)
    gaps: int = 0
    longest_gap_s: float = 0.0
    errors: list[str] = field(default_factory=list)
    error_times: list[float] = field(default_factory=list)  # when each of `errors` came
    skipped_steps: int = 0  # records left out: the bot was behind (MAX_BEHIND_S) or congested
    #: batches left out because the socket took no more (`Link.congested`): the server
    #: read slower than the bot sent, and gets the newest batch late instead
    congested_batches: int = 0
    reconnects: int = 0
    byes: list[str] = field(default_factory=list)  # the server's Bye reasons (why it closed)
    refused: str | None = None
    latencies: list[tuple[float, float]] = field(default_factory=list)  # (arrival, latency)
    #: snapshots (of the sampled ones) whose echo named no step this bot sent and still
    #: knows (none yet played: no echo; or older than KEEP_SENT_S)
    no_echo: int = 0
    fidelity: list[tuple[float, float]] = field(default_factory=list)  # (arrival, error [rad])
    rtt: list[float] = field(default_factory=list)
    nonfinite: int = 0  # snapshots holding a NaN or an infinity (there must be none)


class ReplayBot:
    """Plays an UpstreamStream into a room from step `phase` on, in full mode (PLIANT)."""

    def __init__(
        self,
        url: str,
        stream: UpstreamStream,
        name: str,
        *,
        phase: int = 0,
        batch: int = 10,
        token: str | None = None,
        clock: Clock = time.monotonic,
        sleep: Callable[[float], Awaitable[None]] = asyncio.sleep,
    ) -> None:
        self.url = url
        self.stream = stream
        self.batch = batch
        self.token = token
        self.clock = clock
        self._sleep = sleep
        self.description = AvatarDescription()
        self.bodies = build_avatar(self.description).bodies
        self.stats = ReplayStats(name)
        self.frames = ReplayFrames.shared(stream, batch)
        self.phase = (phase % self.frames.period) // batch * batch  # a loop position's start
        self._key_next = True  # the next batch is key-coded: a new connection, or a hole
        self._sent: dict[int, float] = {}  # a batch's first own step -> when it was sent
        self._next_sample = -math.inf  # [s] the arrival from which the next sample is taken
        self._resume: str | None = None
        self._stop = asyncio.Event()
        self.link: Link | None = None

    def stop(self) -> None:
        self._stop.set()

    async def run(self, seconds: float, join_timeout: float = JOIN_TIMEOUT_S) -> ReplayStats:
        """Play for `seconds` (wall) from the first Welcome on; reconnect and resume when
        the connection drops. A join that takes longer than `join_timeout` [s] is an error."""
        end = math.inf
        step = 0
        attempt = 0
        self.stats.started_at = self.clock()
        while not self._stop.is_set() and self.clock() < end:
            link = Link(self.url, self.clock, inbound=own_avatar_only(self._player))
            hello = Hello(
                self.stats.name,
                avatar=self.description.to_dict(),
                token=self.token,
                resume_id=self._resume,
            )
            try:
                welcome = await link.connect(hello, timeout=min(end - self.clock(), join_timeout))
            except ConnectionRefused as e:
                await link.close()
                if e.code == "bad_resume" and self._resume is not None:
                    self._resume = None
                    continue
                self.stats.refused = e.code
                self._error(f"refused: {e.code}")
                break
            except ServerGone as e:
                await link.close()
                attempt += 1
                if attempt > 6 or self.clock() >= end:
                    self._error(f"cannot join: {e}")
                    break
                await self._sleep(min(0.25 * 2**attempt, 4.0))
                continue
            if self._resume is not None:
                self.stats.reconnects += 1
            attempt = 0
            self._resume = welcome.resume_id
            self.stats.player_id = int(welcome.player_id)
            if self.stats.joined_at is None:
                self.stats.joined_at = self.clock()
                end = self.stats.joined_at + seconds
            self.link = link
            step = await self._play(link, step, end)
            with contextlib.suppress(ServerGone):
                if self._stop.is_set() or self.clock() >= end:
                    await link.send(Bye("done"))
            await link.close()
        return self.stats

    def _error(self, what: str) -> None:
        self.stats.errors.append(what)
        self.stats.error_times.append(self.clock())

    def _player(self) -> int | None:
        return self.stats.player_id

    def _frame(self, step: int) -> bytes:
        """The encoded batch of own steps step .. step + batch - 1."""
        position = (self.phase + step) // self.batch
        key, self._key_next = self._key_next, False
        return self.frames.frame(position, step, key)

    async def _play(self, link: Link, step: int, end: float) -> int:
        h = self.stream.timestep
        reader = asyncio.create_task(self._receive(link))
        self._key_next = True  # a new connection starts a new Upstream stream
        t0 = self.clock() - step * h
        last_ping = -1.0
        try:
            while not self._stop.is_set() and not link.closed.is_set() and self.clock() < end:
                await self._sleep(max(t0 + (step + self.batch) * h - self.clock(), 0.0))
                owed = int((self.clock() - t0) / h) - step  # records due and not sent
                if owed > round(MAX_BEHIND_S / h):
                    skip = (owed - self.batch) // self.batch * self.batch
                    step += skip
                    self.stats.skipped_steps += skip
                    self._key_next = True  # the stream jumps: no delta across it
                if link.congested():  # the server reads slower than we send
                    step += self.batch  # this batch is stale before it could go: skipped
                    self.stats.skipped_steps += self.batch
                    self.stats.congested_batches += 1
                    self._key_next = True  # the next one sent starts a key batch
                    continue
                try:
                    await link.send_frame(self._frame(step))
                except ServerGone:
                    break
                now = self.clock()
                self._sent[step] = now
                step += self.batch
                self.stats.batches += 1
                if now - last_ping >= 1.0:
                    with contextlib.suppress(ServerGone):
                        await link.send(Ping(now))
                    last_ping = now
                keep = round(KEEP_SENT_S / h / self.batch)  # batches
                if len(self._sent) > 2 * keep:
                    horizon = step - keep * self.batch
                    self._sent = {k: v for k, v in self._sent.items() if k >= horizon}
        finally:
            reader.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await reader
        return step

    async def _receive(self, link: Link) -> None:
        period = 1.0 / 60.0
        while True:
            msg = await link.inbox.get()
            now = self.clock()
            if isinstance(msg, Snapshot):
                st = self.stats
                if st.snapshot_times:
                    gap = now - st.snapshot_times[-1]
                    if gap > GAP_FACTOR * period:
                        st.gaps += 1
                        st.longest_gap_s = max(st.longest_gap_s, gap)
                st.snapshots += 1
                st.snapshot_times.append(now)
                if not _finite(msg):
                    st.nonfinite += 1
                self._observe(now, msg)
            elif isinstance(msg, Pong):
                self.stats.rtt.append(now - msg.client_time)
            elif isinstance(msg, Bye):
                self.stats.byes.append(msg.reason)
            elif isinstance(msg, Error):
                self._error(f"{msg.code}: {msg.message}")
                if breaks_stream(msg):
                    self._key_next = True  # frames were dropped: mend it with one key batch

    def _observe(self, arrival: float, snap: Snapshot) -> None:
        """Latency and fidelity at the step the snapshot echoes (one sample per SAMPLE_S)."""
        if arrival < self._next_sample:
            return
        pid = self.stats.player_id
        mine = next((b for b in snap.bodies if int(b.player_id) == pid), None)
        if mine is None or mine.quaternions.shape[0] != len(self.bodies):
            return
        self._next_sample = arrival + SAMPLE_S
        echo = snap.echo
        made = None if echo is None else self._sent.get(echo // self.batch * self.batch)
        if echo is None or made is None:
            self.stats.no_echo += 1
            return
        self.stats.latencies.append((arrival, arrival - made))
        ref = self.stream.relative[(self.phase + echo) % self.frames.period]  # (nb-1, 4)
        seen = relative_rotations(mine.quaternions, self.bodies)
        dots = np.abs(np.sum(ref * seen, axis=-1)).clip(0.0, 1.0)
        self.stats.fidelity.append((arrival, float(np.mean(2.0 * np.arccos(dots)))))
