"""One WebSocket connection: bytes in and out of the sans-I/O ServerConnection.

The session authenticates, joins its player to the room, feeds the player's
jitter buffer and sends what the connection queues. It addresses its own
player only: nothing it receives names another player (Upstream has no
player field; the player is the one this connection's Hello made).
"""

from __future__ import annotations

import asyncio
import contextlib
import hmac
import json
import logging
import socket
import threading
from collections.abc import Callable, MutableMapping
from typing import TYPE_CHECKING, Any

import numpy as np
from fastapi import WebSocket
from starlette.websockets import WebSocketState

from pliant.server.linger import LINGER_S, linger
from pliant.server.liveness import Liveness
from pliant.server.player import Player
from pliant.server.room import JoinError
from pliant.server.threads import in_background
from pliant.shared.avatar import AvatarDescription, AvatarModel, build_avatar
from pliant.shared.avatar_checks import check_model
from pliant.shared.errors import ConfigError, PliantError, SkeletonError
from pliant.shared.protocol import (
    Bye,
    ErrorCode,
    Hello,
    Limits,
    Ping,
    PlayerId,
    Pong,
    Refuse,
    ServerConnection,
    State,
    Upstream,
    Welcome,
    encode,
)
from pliant.shared.protocol.limits import TokenBucket

if TYPE_CHECKING:
    from pliant.server.hub import Hub

log = logging.getLogger("pliant.session")

# A connection whose writer still holds this many frames while its socket takes no more
# gets no new snapshot: the next one it gets is the newest, late, never a queue of old
# ones (its stream stays decodable: each connection's snapshots are delta-coded against
# what it was last sent).
BEHIND_FRAMES = 2
SLOW_READER_S = 4.0  # [s] a connection behind this long without a break is dropped
MAX_QUEUED_FRAMES = 240  # whatever else piles up (Errors, Pongs): past this, dropped too
SEND_BUFFER_BYTES = 16 * 1024  # the kernel's send buffer per connection (not auto-tuned)
#: [s] of a client's allowed byte rate (`Limits.bytes_per_s`) that the kernel holds unread
#: per connection (`receive_buffer_bytes`): auto-tuned, the receive buffer grew to hundreds
#: of kB a player at 16 players (tens of seconds of its batches, read late and in order),
#: where a fixed one fills, so that a client that cannot send skips to its newest batch
RECEIVE_BUFFER_S = 0.2
WRITE_HIGH_BYTES = 16 * 1024  # the transport's own buffer before its writer waits
HELLO_TIMEOUT_S = 10.0  # a connection that says nothing for this long is closed
TRANSPORT_KEY = "pliant.transport"  # where app.TransportOf puts a connection's transport
HANG_UP_S = LINGER_S  # [s] at most from a policy close frame to closing the socket
CLOSE_POLICY = 1008  # the close code of a connection cut for its conduct (limits, errors)
READ_PACE = 2.0  # a connection's frames are read at most this many times its frame limit
NO_RESUME = "no avatar waits under that resume_id for this player name and token"


def receive_buffer_bytes(limits: Limits) -> int:
    """The kernel receive buffer of a player's socket [bytes]: RECEIVE_BUFFER_S of the
    byte limit's rate (19 200 at the defaults: at 9 600 a 300 KiB frame took 2.5 to 3 s
    over loopback, the kernel dropping segments too large for the buffer), 4 KiB to
    256 KiB."""
    return int(min(max(RECEIVE_BUFFER_S * limits.bytes_per_s, 4096.0), 256.0 * 1024))


def _transport_of(ws: WebSocket, limits: Limits) -> asyncio.Transport | None:
    """The connection's transport (app.TransportOf puts it in the scope), if known; its
    kernel send buffer fixed at SEND_BUFFER_BYTES and its own at WRITE_HIGH_BYTES:
    auto-tuned, the first grows to megabytes, seconds of snapshots that a slow reader
    would get late, and 64 KiB plus 128 (as the kernel counts 64) held 20 s of a
    two-avatar room's snapshots before the skipping began (`Session.behind`). Its kernel
    receive buffer is fixed too (`receive_buffer_bytes`): what the server cannot read yet
    then waits in the client, which skips to its newest batch (client/net.py), and not
    in a queue of seconds that the room would get late (uvicorn's protocol holds no more
    than one read of it: it stops reading while a frame waits for the session)."""
    transport = ws.scope.get(TRANSPORT_KEY)
    if not isinstance(transport, asyncio.Transport):
        return None
    with contextlib.suppress(Exception):  # 64 KiB by default: seconds of a player's snapshots
        transport.set_write_buffer_limits(high=WRITE_HIGH_BYTES)
    sock = transport.get_extra_info("socket")
    if sock is not None:
        with contextlib.suppress(OSError):
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, SEND_BUFFER_BYTES)
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, receive_buffer_bytes(limits))
    return transport


def _build_checked(desc: AvatarDescription) -> AvatarModel:
    """Build the avatar and refuse a model the room could not step (avatar_checks)."""
    try:
        avatar = build_avatar(desc)
    except ValueError as e:  # MuJoCo's compiler, which names the element
        if isinstance(e, PliantError):
            raise
        what = " ".join(str(e).split())
        raise SkeletonError(f"the model does not compile: {what}") from None
    check_model(avatar)
    return avatar


class AvatarCache:
    """Built avatars by model hash, so that a returning client may send the hash alone,
    and by description, so that the same description is built once (a build costs tens of
    milliseconds of CPU: reconnecting clients must not be able to make the server spend
    that again and again)."""

    def __init__(self, size: int = 256) -> None:
        self._by_hash: dict[str, AvatarModel] = {}
        self._by_description: dict[str, AvatarModel] = {}
        self._size = size
        self._lock = threading.Lock()

    def get(self, model_hash: str) -> AvatarModel | None:
        with self._lock:
            return self._by_hash.get(model_hash)

    async def build(self, description: dict[str, Any]) -> AvatarModel:
        desc = AvatarDescription.from_dict(description)
        key = json.dumps(desc.to_dict(), sort_keys=True)
        with self._lock:
            known = self._by_description.get(key)
        if known is not None:
            return known
        avatar = await in_background(_build_checked, desc)
        with self._lock:
            for cache, k in ((self._by_hash, avatar.hash), (self._by_description, key)):
                if len(cache) >= self._size:
                    cache.pop(next(iter(cache)))
                cache[k] = avatar
        return avatar


class Session:
    def __init__(
        self,
        ws: WebSocket,
        hub: Hub | None,
        avatars: AvatarCache,
        clock: Callable[[], float],
        limits: Limits | None = None,
        answered: Callable[[], None] | None = None,
        stalled: Callable[[], float] | None = None,
    ):
        """answered: called once when the handshake is over (Welcome, Refuse, or the
        connection ended first): the server's count of open handshakes. stalled: [s] the
        event loop's lateness so far (`LoopBeat.stalled`): what a client sent while the
        loop could read nothing arrives at once afterwards, and is not held against its
        rate limits (an honest client's frames, delayed by the server's own stall, were
        rate_limited in the soak)."""
        self.ws = ws
        self.hub = hub
        self.avatars = avatars
        self.clock = clock
        step_s = hub.room.config.timestep if hub is not None else None
        self.conn = ServerConnection(
            clock=clock, limits=limits or Limits(), stalled=stalled, step_s=step_s
        )
        self.player: Player | None = None
        self.generation = 0  # the player's generation when this connection got it
        self.spectator = False
        self.welcome_tick: int | None = None  # snapshots of ticks after this one are ours
        self.snapshots_sent = 0
        self.snapshots_skipped = 0
        self.bytes_queued = 0  # every frame this connection was handed to send [bytes]
        self._behind_since: float | None = None  # when the current run of skips began
        self.token: str | None = None  # the join token this connection was admitted with
        self.address = ""  # the peer's address, for logs
        self._said_bye = False
        self._finished = False
        self._answered = answered
        self._limits = limits or Limits()
        lim = self._limits
        self._pace = TokenBucket(READ_PACE * lim.frames_per_s, READ_PACE * lim.frame_burst, clock())
        self._queue: asyncio.Queue[bytes] = asyncio.Queue()
        self._writer: asyncio.Task[None] | None = None
        self._closer: asyncio.Task[None] | None = None
        self.liveness = Liveness(ws.receive)  # reads ahead during a join: is the peer there?
        self._transport = _transport_of(ws, lim)  # looked up once: `behind` runs per snapshot
        #: reading goes on while set (the default). A test clears it to hold this
        #: connection's reader back, as a busy loop does, while its client sends on.
        self.reading = asyncio.Event()
        self.reading.set()

    @property
    def ready(self) -> bool:
        return self.conn.state is State.OPEN

    @property
    def closed(self) -> bool:
        return self.conn.state is State.CLOSED

    # --- sending ------------------------------------------------------------

    def behind(self) -> bool:
        """Is this connection still writing older frames? Then the hub skips this
        snapshot for it (`skipped`), and one behind for SLOW_READER_S is dropped."""
        if self._queue.qsize() < BEHIND_FRAMES or not self._socket_full():
            self._behind_since = None
            return False
        return True

    def _socket_full(self) -> bool:
        """Does the transport hold bytes the kernel has not taken? (Frames merely waiting
        for the writer's turn on a busy loop are no sign of a slow reader.)"""
        if self._transport is None:
            return True  # unknown: the queue alone says
        return self._transport.get_write_buffer_size() > 0

    def skipped(self) -> None:
        """The hub did not send this connection a snapshot: it is behind."""
        self.snapshots_skipped += 1
        now = self.clock()
        if self._behind_since is None:
            self._behind_since = now
        elif now - self._behind_since > SLOW_READER_S and self.conn.state is not State.CLOSED:
            self._cut("the client does not keep up with the snapshots")

    def flush_nowait(self) -> None:
        """Move what the connection queued to the writer; drop a client that cannot keep up."""
        frames = self.conn.data_to_send()
        self.bytes_queued += sum(len(f) for f in frames)
        if self.hub is not None and frames:
            with self.hub.room.metrics.lock:
                self.hub.room.metrics.bytes_out += sum(len(f) for f in frames)
        for f in frames:
            self._queue.put_nowait(f)
        if self._queue.qsize() > MAX_QUEUED_FRAMES and self.conn.state is not State.CLOSED:
            self._cut("the client does not keep up with what it is sent")
        if self._writer is None:
            self._writer = asyncio.create_task(self._write())

    def _cut(self, reason: str) -> None:
        """Bye(reason) with a policy close: the client cannot keep up."""
        self.conn.close(reason, CLOSE_POLICY)
        for f in self.conn.data_to_send():
            self._queue.put_nowait(f)
        # the reader waits on the socket: closing it ends the session
        self._closer = asyncio.create_task(self._close_socket(CLOSE_POLICY))

    async def _write(self) -> None:
        while True:
            frame = await self._queue.get()
            if self.ws.application_state is not WebSocketState.CONNECTED:
                return
            try:
                await self.ws.send_bytes(frame)
            except Exception:  # the peer went away; the reader notices
                return

    async def _close_socket(self, code: int) -> None:
        policy = code == CLOSE_POLICY
        transport = self.ws.scope.get(TRANSPORT_KEY) if policy else None
        if not isinstance(transport, asyncio.Transport) or transport.is_closing():
            transport = None
        if transport is not None:
            transport.pause_reading()  # a flood costs nothing more while the Bye goes out
        await self._drain()
        with contextlib.suppress(Exception):
            await self.ws.close(code)
        if transport is not None:
            # what the peer sends now is read and dropped unparsed, our side half-closed,
            # the socket closed when the peer closes or after LINGER_S (server/linger.py):
            # the flood costs the loop nothing, and the peer gets to read its Bye
            linger(transport)

    async def refuse(self, code: str, message: str) -> None:
        """Refuse outside the connection's state machine (no Hello to answer yet)."""
        with contextlib.suppress(Exception):
            await self.ws.send_bytes(encode(Refuse(code, message)))
            await self.ws.close(1000)

    async def close(self, reason: str) -> None:
        if self.conn.state is not State.CLOSED:
            self.conn.send(Bye(reason))
        self.flush_nowait()
        await self._close_socket(1000)

    async def _drain(self, timeout: float = 1.0) -> None:
        with contextlib.suppress(TimeoutError):
            async with asyncio.timeout(timeout):
                while not self._queue.empty() and self._writer is not None:
                    if self._writer.done():
                        return
                    await asyncio.sleep(0.005)

    def _reject(self, code: str, detail: str) -> None:
        """An application-level protocol error of the client: Error, counted like any other
        (too many close the connection)."""
        self.conn.reject(code, detail)

    # --- receiving -----------------------------------------------------------

    async def _receive(self) -> MutableMapping[str, Any]:
        if self.conn.hello is None:
            async with asyncio.timeout(HELLO_TIMEOUT_S):
                return await self.liveness.receive()
        return await self.liveness.receive()

    async def serve(self) -> None:
        """Read frames until the connection closes (Bye, Refuse, a limit, the socket)."""
        if self.hub is None:
            name = self.ws.path_params.get("name", "")
            with contextlib.suppress(Exception):
                await self._receive()  # answer the Hello, so the client reads a Refuse
            await self.refuse(ErrorCode.UNKNOWN_ROOM, f"no room {name!r}; GET /rooms lists them")
            return
        metrics = self.hub.room.metrics
        while self.conn.state is not State.CLOSED:
            try:
                message = await self._receive()
            except TimeoutError:
                await self.refuse(ErrorCode.UNEXPECTED, f"no Hello within {HELLO_TIMEOUT_S} s")
                return
            if message["type"] == "websocket.disconnect":
                self.conn.receive_eof()
                break
            errors, drops = self.conn.error_count, self.conn.dropped_frames
            data = message.get("bytes")
            if data is None:
                text = message.get("text") or ""
                size = len(text.encode("utf-8", "replace"))
                with metrics.lock:
                    metrics.bytes_in += size
                self.conn.receive_text(size)
            else:
                with metrics.lock:
                    metrics.bytes_in += len(data)
                self.conn.receive_data(data)
                for event in self.conn.events_received():
                    if self.closed and not isinstance(event, Bye):
                        break
                    await self._handle(event)
            rejected = self.conn.error_count - errors + self.conn.dropped_frames - drops
            if rejected:
                with metrics.lock:
                    metrics.rejected += rejected
            self.flush_nowait()
            if self.conn.state is not State.CONNECTING:
                self._handshake_over()
            await self._pace_reading()
        await self._close_socket(self._close_code())

    def _close_code(self) -> int:
        code = self.conn.close_code or 1000
        return code if 1000 <= code < 5000 and code not in (1005, 1006, 1015) else 1000

    async def _handle(self, event: object) -> None:
        assert self.hub is not None
        room = self.hub.room
        if isinstance(event, Hello):
            try:
                await self._hello(event)
            except Exception:
                log.exception("room %r: the join of %r failed", room.name, event.player_name)
                if self.conn.state is State.CONNECTING:
                    self.conn.send(Refuse(ErrorCode.SERVER_ERROR, "the server failed to join you"))
        elif isinstance(event, Upstream) and self.player is not None:
            if self.player.generation != self.generation:
                return  # taken over by a resume on another connection: this one is closing
            try:
                room.push(self.player.player_id, event, self.clock())
            except ConfigError as e:  # arrays that do not fit the avatar
                self._reject(ErrorCode.BAD_SHAPE, f"Upstream: {e}")
        elif isinstance(event, Ping):
            self.conn.send(Pong(event.client_time, room.server_time))
        elif isinstance(event, Bye):
            self._said_bye = True

    def _welcome(self, p: Player) -> Welcome:
        room = self.hub.room  # type: ignore[union-attr]
        idx = room.sim.index(p.player_id)
        self.welcome_tick = room.tick
        return Welcome(
            player_id=PlayerId(p.player_id),
            resume_id=p.resume_id,
            avatar_mjcf=p.avatar.mjcf,
            avatar_hash=p.avatar.hash,
            timestep=room.config.timestep,
            gains={"kp": idx.kp.copy(), "kv": idx.kv.copy()},
            joint_names=p.avatar.joint_names,
            server_step=self.welcome_tick,
            server_time=room.server_time,
            snapshot_rate=room.config.snapshot_rate,
            torque_limits=p.avatar.torque_limit.copy(),
        )

    async def _hello(self, hello: Hello) -> None:
        assert self.hub is not None
        room = self.hub.room
        # a token room is private: watching it needs a token as much as playing in it
        if room.config.require_token and not room.tokens.check(hello.token, hello.player_name):
            self.conn.send(
                Refuse(ErrorCode.BAD_TOKEN, "this room needs a join token for your player name")
            )
            return
        resumed = self._waiting(hello) if hello.resume_id is not None else None
        if hello.resume_id is not None and resumed is None:
            self.conn.send(Refuse(ErrorCode.BAD_RESUME, NO_RESUME))
            return
        if hello.token and room.config.require_token:
            holder = self.hub.claims.get(hello.token)
            taken = holder is not None and holder is not self and holder.holds_token()
            if taken and (resumed is None or holder.player is not resumed):  # type: ignore[union-attr]
                self.conn.send(
                    Refuse(
                        ErrorCode.BAD_TOKEN,
                        "this token is in use by another connection (a token admits one "
                        "at a time; to take your avatar back, send its resume_id)",
                    )
                )
                return
            self.hub.claims[hello.token] = self  # before any await: no second join races in
            self.token = hello.token
        if hello.mode == "spectator":
            self.spectator = True
            self.welcome_tick = room.tick
            self.conn.send(
                Welcome(
                    PlayerId(0),
                    "spectator",
                    "",
                    "0" * 64,
                    room.config.timestep,
                    {},
                    (),
                    self.welcome_tick,
                    room.server_time,
                    room.config.snapshot_rate,
                    np.zeros(0),
                )
            )
            return
        if hello.resume_id is not None:
            p = room.resume(hello.resume_id)
            if p is None or p is not resumed:  # it expired meanwhile
                self.conn.send(Refuse(ErrorCode.BAD_RESUME, NO_RESUME))
                return
            self.player, self.generation = p, p.generation
            for other in list(self.hub.sessions):  # an old connection still holding it
                if other is not self and other.player is p and other._closer is None:
                    other._closer = asyncio.create_task(
                        other.close("resumed on another connection")
                    )
            self.conn.send(self._welcome(p))
            return
        if hello.avatar is not None:
            try:
                avatar = await self.avatars.build(dict(hello.avatar))
            except PliantError as e:  # the checks say what is wrong, in words
                self.conn.send(Refuse(ErrorCode.BAD_AVATAR, f"avatar: {e}"[:1000]))
                return
            except Exception:  # a description no check foresaw: a bug to fix, logged once
                log.exception(
                    "room %r: an avatar of %r built no model", room.name, hello.player_name
                )
                self.conn.send(
                    Refuse(
                        ErrorCode.BAD_AVATAR,
                        "this avatar description builds no model (see docs/protocol.md, "
                        "'The avatar description')",
                    )
                )
                return
        else:
            found = self.avatars.get(hello.avatar_hash or "")
            if found is None:
                self.conn.send(
                    Refuse(ErrorCode.UNKNOWN_AVATAR, "unknown avatar_hash: send the description")
                )
                return
            avatar = found
        try:
            async with self.liveness.watching():  # Hello.method was checked on the wire
                alive = self.liveness.alive
                self.player = await room.join(
                    hello.player_name, avatar, hello.method, hello.mode, alive
                )
        except JoinError as e:
            self.conn.send(Refuse(e.code, str(e)[:1000]))
            return
        except PliantError as e:
            self.conn.send(Refuse(ErrorCode.BAD_AVATAR, str(e)[:1000]))
            return
        self.generation = self.player.generation
        self.hub.player_tokens[self.player.player_id] = self.token
        if self.conn.state is State.CONNECTING:
            self.conn.send(self._welcome(self.player))

    def _waiting(self, hello: Hello) -> Player | None:
        """The player `hello.resume_id` names, if it joined under the same player name and
        token as this Hello carries (a resume id alone is no credential)."""
        assert self.hub is not None
        players = list(dict(self.hub.room.players).values())  # a copy: the dict is shared
        for p in players:
            if p.resume_id is None or hello.resume_id is None:
                continue
            if not hmac.compare_digest(p.resume_id, hello.resume_id):
                continue
            joined = self.hub.player_tokens.get(p.player_id) or ""
            same_token = hmac.compare_digest(joined, hello.token or "")
            same_name = hmac.compare_digest(p.name.encode(), hello.player_name.encode())
            return p if same_name and same_token else None
        return None

    def holds_token(self) -> bool:
        """Whether this connection still holds its token: open, or ended without Bye while
        its avatar waits for a resume."""
        if self.hub is None or self.token is None:
            return False
        if not self._finished:
            return True
        p = self.player
        return (
            p is not None
            and not self._said_bye
            and self.hub.room.players.get(p.player_id) is p
            and p.generation == self.generation
        )

    async def _pace_reading(self) -> None:
        """Read at most READ_PACE times the frame limit: a flood then costs the event loop
        (everyone's snapshots, /healthz) no more than that, its excess frames wait in the
        peer's socket, and enough of them are still read and dropped for the limits to
        see the flood and close it after `flood_grace_s`."""
        if not self.reading.is_set():
            await self.reading.wait()
        now = self.clock()
        if self._pace.allow(1.0, now):
            return
        await asyncio.sleep((1.0 - self._pace.tokens) / self._pace.rate)
        self._pace.allow(1.0, self.clock())

    def _handshake_over(self) -> None:
        if self._answered is not None:
            answered, self._answered = self._answered, None
            answered()

    async def finish(self) -> None:
        """After the connection: a Bye leaves the room, a drop keeps the avatar for resume_s."""
        self._finished = True
        self._handshake_over()
        if self._writer is not None:
            self._writer.cancel()
        hub, token = self.hub, self.token
        mine = hub is not None and token is not None and hub.claims.get(token) is self
        if mine and not self.holds_token():
            del hub.claims[token]  # type: ignore[union-attr,arg-type]
        if self.player is None or self.hub is None:
            return
        if self._said_bye:
            if await self.hub.room.leave(self.player.player_id, self.generation):
                self.hub.player_tokens.pop(self.player.player_id, None)
        else:
            self.hub.room.disconnected(self.player.player_id, self.generation)
