"""Sans-I/O connections, in the style of websockets' protocol objects.

A connection turns received frames into messages and messages into frames; it never
touches a socket or a clock of its own. The shell (an asyncio or browser WebSocket
handler) moves bytes:

    conn.receive_data(frame)           # one complete binary WebSocket message
    for msg in conn.events_received(): ...
    conn.send(msg)
    for frame in conn.data_to_send(): await ws.send(frame)
    if conn.state is State.CLOSED: await ws.close(conn.close_code or 1000)

`receive_data` never raises: an invalid or unexpected frame is counted and, on the
server, answered with an Error (before the handshake: with Refuse, then closed). Sending a
message the state does not allow is a bug of the caller and raises ProtocolError.
"""

from __future__ import annotations

import enum
import time
from collections.abc import Callable, Iterable

import msgpack

from pliant.shared.errors import ProtocolError
from pliant.shared.protocol.codec import StreamGap, decode, encode
from pliant.shared.protocol.codes import ErrorCode
from pliant.shared.protocol.limits import ErrorWindow, Limits, SentClock, TokenBucket
from pliant.shared.protocol.messages import (
    CLIENT_TO_SERVER,
    PROTOCOL_VERSION,
    SERVER_TO_CLIENT,
    Bye,
    Error,
    Hello,
    Message,
    Pong,
    Refuse,
    Snapshot,
    Upstream,
    Welcome,
)
from pliant.shared.protocol.snapshot_encoding import SnapshotHistory
from pliant.shared.protocol.snapshot_fields import AvatarCache
from pliant.shared.protocol.upstream_encoding import UpstreamHistory

Clock = Callable[[], float]

CLOSE_NORMAL = 1000
CLOSE_GOING_AWAY = 1001
CLOSE_ABNORMAL = 1006  # no Bye: the transport ended
CLOSE_POLICY = 1008  # rate limits or too many errors
SEND_A_KEY = "send a key batch"  # how the server's gap notice ends (docs/protocol.md, 5)


def breaks_stream(msg: Error) -> bool:
    """Whether an Error from the server means that its Upstream stream has a hole, so
    that the client's next batch must be key-coded: `rate_limited` (frames were dropped),
    or the notice that a delta batch did not continue (sent once per hole, also when the
    drop fell into an episode whose `rate_limited` was already said). The browser's rule
    is the same (web/src/refusals.js `breaksStream`)."""
    return msg.code == ErrorCode.RATE_LIMITED or SEND_A_KEY in msg.message


_UPSTREAM = msgpack.packb("Upstream")
PEEK_BYTES = 64 * 1024  # larger frames are counted when read (an honest batch is ~1-8 kB)


def _first_step(data: bytes) -> int | None:
    """An Upstream frame's `first_step`, read off its msgpack map without decoding the
    batch (None for anything else, or anything that does not parse: the decoder says)."""
    if len(data) > PEEK_BYTES or _UPSTREAM not in data[:32]:
        return None
    try:
        wire = msgpack.unpackb(data, raw=False, strict_map_key=True)
    except Exception:
        return None
    step = wire.get("first_step") if isinstance(wire, dict) else None
    return step if isinstance(step, int) and 0 <= step < 2**53 else None


class State(enum.Enum):
    CONNECTING = "connecting"  # before Welcome (server: before it sends Welcome)
    OPEN = "open"
    CLOSED = "closed"


class _Connection:
    """What both ends share: framing, limits, error counting, closing."""

    _incoming: tuple[type[Message], ...] = ()
    _outgoing: tuple[type[Message], ...] = ()

    def __init__(
        self,
        clock: Clock,
        limits: Limits | None,
        stalled: Clock | None = None,
        step_s: float | None = None,
    ):
        self.state = State.CONNECTING
        self.close_reason: str | None = None
        self.close_code: int | None = None
        self.error_count = 0
        self.last_error: ProtocolError | None = None
        self.dropped_frames = 0
        self._clock = clock
        self._limits = limits or Limits()
        now = clock()
        self._frames: TokenBucket | None = None
        self._bytes: TokenBucket | None = None
        if limits is not None:
            self._frames = TokenBucket(limits.frames_per_s, limits.frame_burst, now)
            self._bytes = TokenBucket(limits.bytes_per_s, limits.byte_burst, now)
        self._errors = ErrorWindow(self._limits.max_errors, self._limits.error_window_s)
        self._stalled = stalled  # [s] so far that the reader's loop could not read (limits.py)
        self._stalled_seen = stalled() if stalled is not None else 0.0
        self._sent_clock = SentClock(step_s) if step_s else None  # frames counted when sent
        self._flood_start: float | None = None
        self._last_drop = -float("inf")
        self._gap = False  # frames were dropped since the last Upstream that decoded
        self._gap_told = False
        self._events: list[Message] = []
        self._output: list[bytes] = []
        self.snapshots = SnapshotHistory()  # the snapshot stream's history (server -> client)
        self.upstream = UpstreamHistory()  # the Upstream stream's history (client -> server)

    # --- the shell's side ----------------------------------------------------------------

    def receive_data(self, data: bytes) -> None:
        """Take one received frame; never raises."""
        if self.state is State.CLOSED:
            return
        now = self._clock()
        if not self._within_limits(len(data), self._sent_at(data, now), now):
            return
        try:
            msg = decode(data, snapshots=self.snapshots, upstream=self.upstream)
        except StreamGap as exc:
            if not self._gap:
                self._violation(exc, now)
            elif not self._gap_told:  # our drops broke its stream: said once, not counted
                self._gap_told = True
                self._report(
                    ProtocolError(
                        exc.code,
                        f"{exc.detail}: frames were dropped (rate_limited); {SEND_A_KEY}",
                    )
                )
            return
        except ProtocolError as exc:
            self._violation(exc, now)
            return
        if isinstance(msg, Upstream):
            self._gap = self._gap_told = False
        if not isinstance(msg, self._incoming):
            self._violation(
                ProtocolError(ErrorCode.UNEXPECTED, f"{type(msg).__name__} goes the other way"),
                now,
            )
            return
        if isinstance(msg, Bye):
            self._events.append(msg)
            self._closed(msg.reason, CLOSE_NORMAL)
            return
        self._handle(msg, now)

    def receive_text(self, size: int) -> None:
        """A text frame of `size` bytes arrived: counted against the limits, then rejected."""
        if self.state is State.CLOSED:
            return
        now = self._clock()
        if self._within_limits(size, now, now):
            self.reject(
                ErrorCode.MALFORMED,
                "a text frame: the protocol is binary msgpack frames (docs/protocol.md)",
            )

    def reject(self, code: str, detail: str) -> None:
        """The application found a decoded message invalid (e.g. the wrong number of DoFs for
        this avatar): reported and counted like an invalid frame; too many close."""
        if self.state is not State.CLOSED:
            self._violation(ProtocolError(code, detail), self._clock())

    def receive_eof(self) -> None:
        """The transport ended (the socket closed without a Bye, or after one)."""
        if self.state is not State.CLOSED:
            self._closed("connection lost", CLOSE_ABNORMAL)

    def events_received(self) -> list[Message]:
        events, self._events = self._events, []
        return events

    def data_to_send(self) -> list[bytes]:
        frames, self._output = self._output, []
        return frames

    def send(self, msg: Message) -> None:
        """Queue `msg`; raises ProtocolError("unexpected") if the state forbids it."""
        if self.state is State.CLOSED:
            raise ProtocolError(ErrorCode.UNEXPECTED, "the connection is closed")
        if not isinstance(msg, self._outgoing):
            raise ProtocolError(
                ErrorCode.UNEXPECTED, f"this end does not send {type(msg).__name__}"
            )
        self._check_send(msg)
        self._output.append(encode(msg, snapshots=self.snapshots, upstream=self.upstream))
        if isinstance(msg, Bye):
            self._closed(msg.reason, CLOSE_NORMAL)
        else:
            self._sent(msg)

    def close(self, reason: str = "", code: int = CLOSE_NORMAL) -> None:
        """Send Bye(reason) and close (nothing happens if already closed)."""
        if self.state is State.CLOSED:
            return
        self._output.append(encode(Bye(reason[:1024])))
        self._closed(reason, code)

    # --- for the two ends ----------------------------------------------------------------

    def _handle(self, msg: Message, now: float) -> None:
        raise NotImplementedError

    def _check_send(self, msg: Message) -> None:
        raise NotImplementedError

    def _sent(self, msg: Message) -> None:
        pass

    def _report(self, exc: ProtocolError) -> None:
        """Tell the peer about an error it made (only the server can)."""

    def _closed(self, reason: str, code: int) -> None:
        self.state = State.CLOSED
        self.close_reason = reason
        self.close_code = code

    def _violation(self, exc: ProtocolError, now: float) -> None:
        self.error_count += 1
        self.last_error = exc
        self._report(exc)
        if self._errors.add(now) and self.state is not State.CLOSED:
            self.close(f"{ErrorCode.TOO_MANY_ERRORS}: last was {exc}", CLOSE_POLICY)

    def _sent_at(self, data: bytes, now: float) -> float:
        """When the peer sent `data` (SentClock, from an Upstream's first step), else now."""
        if self._sent_clock is None:
            return now
        return self._sent_clock.sent(now, _first_step(data))

    def _within_limits(self, size: int, sent: float, now: float) -> bool:
        """Whether a frame of `size` bytes, sent at `sent` and read at `now` [s], is within
        the limits (counted at `sent`: see SentClock); drops and the flood rule go by now."""
        if self._frames is None or self._bytes is None:
            return True
        stalled = 0.0
        if self._stalled is not None:
            total = self._stalled()
            stalled, self._stalled_seen = max(0.0, total - self._stalled_seen), total
        self._frames.refill(sent, stalled)
        self._bytes.refill(sent, stalled)
        if self._frames.tokens >= 1.0 and self._bytes.tokens >= size:
            self._frames.tokens -= 1.0
            self._bytes.tokens -= size
            return True
        self.dropped_frames += 1
        self._gap = True
        grace = self._limits.flood_grace_s
        if self._flood_start is None or now - self._last_drop > grace:
            self._flood_start = now
            self.last_error = ProtocolError(ErrorCode.RATE_LIMITED, "frames dropped")
            self._report(self.last_error)
        self._last_drop = now
        if now - self._flood_start > grace:
            self.close(f"{ErrorCode.RATE_LIMITED}: the flood went on", CLOSE_POLICY)
        return False


class ServerConnection(_Connection):
    """The server's end of one client's connection.

    CONNECTING: waits for Hello (anything else, or a bad first frame, is refused and
    closes); once Hello arrived the application answers with Welcome (-> OPEN) or Refuse
    (-> CLOSED). OPEN: Upstream, Ping and Bye are accepted. Ping is passed on as an event:
    the application answers it with Pong (it knows the simulation time).
    """

    _incoming = CLIENT_TO_SERVER
    _outgoing = SERVER_TO_CLIENT

    def __init__(
        self,
        *,
        clock: Clock = time.monotonic,
        limits: Limits | None = None,
        stalled: Clock | None = None,
        step_s: float | None = None,
    ):
        """stalled: seconds so far in which the shell's loop could not read (the server's
        loop heartbeat's lateness, a monotone count): frames that waited in the socket
        meanwhile are not held against the rate limits (`TokenBucket`). step_s: the
        room's step [s]: frames are counted against the limits when their Upstream steps
        say they were sent, not when they were read (`SentClock`)."""
        super().__init__(clock, limits or Limits(), stalled, step_s)
        self.hello: Hello | None = None

    def _report(self, exc: ProtocolError) -> None:
        if self.state is not State.CLOSED:
            self._output.append(encode(Error(exc.code, exc.detail[:1024])))

    def _refuse(self, exc: ProtocolError) -> None:
        self.error_count += 1
        self.last_error = exc
        self._output.append(encode(Refuse(exc.code, exc.detail[:1024])))
        self._closed(f"{exc.code}: {exc.detail}", CLOSE_NORMAL)

    def _violation(self, exc: ProtocolError, now: float) -> None:
        if self.hello is None or exc.code == ErrorCode.VERSION_MISMATCH:
            self._refuse(exc)
        else:
            super()._violation(exc, now)

    def _handle(self, msg: Message, now: float) -> None:
        if self.hello is None:
            if not isinstance(msg, Hello):
                self._refuse(ProtocolError(ErrorCode.UNEXPECTED, "the first message is Hello"))
            elif msg.protocol_version != PROTOCOL_VERSION:
                self._refuse(
                    ProtocolError(
                        ErrorCode.VERSION_MISMATCH,
                        f"client speaks {msg.protocol_version}, server {PROTOCOL_VERSION}",
                    )
                )
            else:
                self.hello = msg
                self._events.append(msg)
            return
        if isinstance(msg, Hello):
            self._violation(ProtocolError(ErrorCode.UNEXPECTED, "Hello was sent already"), now)
        elif isinstance(msg, Upstream):
            if self.state is not State.OPEN:
                self._violation(ProtocolError(ErrorCode.UNEXPECTED, "Upstream before Welcome"), now)
            elif self.hello.mode == "spectator":
                self._violation(
                    ProtocolError(ErrorCode.UNEXPECTED, "a spectator sends no Upstream"), now
                )
            elif (msg.torques is None) != (self.hello.mode == "thin"):
                want = "no torques" if self.hello.mode == "thin" else "torques"
                text = f"mode {self.hello.mode!r} sends {want}"
                self._violation(ProtocolError(ErrorCode.BAD_SHAPE, f"Upstream: {text}"), now)
            else:
                self._events.append(msg)
        else:
            self._events.append(msg)

    def _check_send(self, msg: Message) -> None:
        if isinstance(msg, Welcome | Refuse):
            if self.state is not State.CONNECTING or self.hello is None:
                raise ProtocolError(ErrorCode.UNEXPECTED, f"{type(msg).__name__} answers Hello")
        elif isinstance(msg, Snapshot) and self.state is not State.OPEN:
            raise ProtocolError(ErrorCode.UNEXPECTED, "Snapshot before Welcome")
        elif isinstance(msg, Pong) and self.hello is None:
            raise ProtocolError(ErrorCode.UNEXPECTED, "Pong before Hello")

    def _sent(self, msg: Message) -> None:
        if isinstance(msg, Welcome):
            self.state = State.OPEN
        elif isinstance(msg, Refuse):
            self._closed(f"{msg.code}: {msg.message}", CLOSE_NORMAL)

    def queue_frame(self, frame: bytes) -> None:
        """Queue an already encoded frame (see `broadcast`)."""
        self._output.append(frame)


class ClientConnection(_Connection):
    """The client's end. Send Hello first; Welcome -> OPEN, Refuse -> CLOSED. Upstream may
    be sent only when OPEN. Invalid frames from the server are counted (`error_count`,
    `last_error`) and dropped; too many close the connection."""

    _incoming = SERVER_TO_CLIENT
    _outgoing = CLIENT_TO_SERVER

    def __init__(self, *, clock: Clock = time.monotonic, limits: Limits | None = None):
        super().__init__(clock, limits)
        self.hello: Hello | None = None
        self.welcome: Welcome | None = None

    def _handle(self, msg: Message, now: float) -> None:
        if isinstance(msg, Error) and breaks_stream(msg):
            self.upstream.reset()  # the server dropped frames: the next batch is key-coded
        if isinstance(msg, Welcome | Refuse):
            if self.state is not State.CONNECTING or self.hello is None:
                what = type(msg).__name__
                self._violation(ProtocolError(ErrorCode.UNEXPECTED, f"{what} not after Hello"), now)
                return
            self._events.append(msg)
            if isinstance(msg, Welcome):
                self.welcome = msg
                self.state = State.OPEN
            else:
                self._closed(f"{msg.code}: {msg.message}", CLOSE_NORMAL)
        elif isinstance(msg, Snapshot) and self.state is not State.OPEN:
            self._violation(ProtocolError(ErrorCode.UNEXPECTED, "Snapshot before Welcome"), now)
        elif isinstance(msg, Pong) and self.hello is None:
            self._violation(ProtocolError(ErrorCode.UNEXPECTED, "Pong before Hello"), now)
        else:
            self._events.append(msg)

    def _check_send(self, msg: Message) -> None:
        if isinstance(msg, Hello):
            if self.hello is not None:
                raise ProtocolError(ErrorCode.UNEXPECTED, "Hello was sent already")
        elif self.hello is None and not isinstance(msg, Bye):
            raise ProtocolError(ErrorCode.UNEXPECTED, "the first message is Hello")
        elif isinstance(msg, Upstream):
            if self.state is not State.OPEN:
                raise ProtocolError(ErrorCode.UNEXPECTED, "Upstream before Welcome")
            assert self.hello is not None
            if (msg.torques is None) != (self.hello.mode == "thin"):
                raise ProtocolError(ErrorCode.BAD_SHAPE, f"torques and mode {self.hello.mode!r}")

    def _sent(self, msg: Message) -> None:
        if isinstance(msg, Hello):
            self.hello = msg


def broadcast(
    snapshot: Snapshot,
    connections: Iterable[ServerConnection],
    avatars: AvatarCache | None = None,
) -> int:
    """Send `snapshot` to every OPEN connection, encoding it once per distinct snapshot
    history instead of once per connection. -> the number of encodings made.

    `avatars`: share one between the calls that send variants of one snapshot (each
    viewer's `coarse`), so that an avatar coded alike for two streams is coded once."""
    groups: dict[tuple[object, ...], list[ServerConnection]] = {}
    for conn in connections:
        if conn.state is State.OPEN:
            groups.setdefault(conn.snapshots.signature(), []).append(conn)
    for first, *rest in groups.values():
        frame = encode(snapshot, snapshots=first.snapshots, avatars=avatars)
        first.queue_frame(frame)
        for conn in rest:
            conn.snapshots.assign(first.snapshots)
            conn.queue_frame(frame)
    return len(groups)
