"""Rate limits of one connection: token buckets on frames and bytes, and a sliding
window of protocol errors. Time is passed in [s]; nothing here reads a clock."""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

from pliant.shared.errors import ConfigError


@dataclass(frozen=True)
class Limits:
    """What a connection accepts from its peer before it complains, then closes.

    The defaults fit a client sending 50-100 Upstream batches a second (about 20 kB/s)
    and a Ping or two, including the catch-up burst of an honest client after a stall: its
    process (or the server's event loop) was starved for up to a second or two, and the
    frames it owes then arrive at once. `frame_burst` is therefore a second of frames at
    the sustained rate, so that such a burst is never dropped, while a flood (a sustained
    rate above `frames_per_s`) drains it within seconds and is dropped, then cut.
    Frames beyond `frames_per_s` (sustained) and `frame_burst`, or
    bytes beyond `bytes_per_s` and `byte_burst`, are dropped; the first drop of an
    episode is answered with Error "rate_limited", and if drops go on for longer than
    `flood_grace_s` the connection closes. `max_errors` protocol errors within
    `error_window_s` also close it.
    """

    frames_per_s: float = 200.0
    frame_burst: float = 200.0  # 1 s of frames at `frames_per_s`: a stall's catch-up
    bytes_per_s: float = 96_000.0
    byte_burst: float = 512 * 1024.0
    flood_grace_s: float = 2.0
    max_errors: int = 10
    error_window_s: float = 10.0

    def __post_init__(self) -> None:
        for name in ("frames_per_s", "frame_burst", "bytes_per_s", "byte_burst"):
            if not getattr(self, name) > 0:
                raise ConfigError(f"Limits.{name} must be > 0, got {getattr(self, name)}")
        if not self.flood_grace_s >= 0:
            raise ConfigError(f"Limits.flood_grace_s must be >= 0, got {self.flood_grace_s}")
        if self.max_errors < 1:
            raise ConfigError(f"Limits.max_errors must be >= 1, got {self.max_errors}")
        if not self.error_window_s > 0:
            raise ConfigError(f"Limits.error_window_s must be > 0, got {self.error_window_s}")


#: [s] tokens earned by a stall stay usable at least this long after it (TokenBucket).
MIN_EXTRA_S = 1.0


class TokenBucket:
    """`rate` tokens per second, at most `burst` saved; starts full.

    A stall of the reader (`refill(now, stalled)`: seconds in which the reader could not
    read at all, its event loop busy elsewhere) earns tokens beyond `burst`: what the peer
    sent meanwhile waited in the socket and arrives at once when reading resumes, a burst
    made by the reader's own scheduling, not by the peer. Those tokens, `rate` per second
    stalled, are the ones a reader that had kept up would have refilled while reading the
    same frames as they came; they expire `max(stalled, 1 s)` after the stall (by then
    its backlog is read), so no peer saves them up for later.
    """

    def __init__(self, rate: float, burst: float, now: float):
        self.rate = rate
        self.burst = burst
        self.tokens = burst
        self._last = now
        self._extra = 0.0  # tokens allowed above `burst`, earned by stalls
        self._extra_until = now

    def refill(self, now: float, stalled: float = 0.0) -> None:
        """Add the tokens earned since the last call (a clock going back adds none);
        `stalled` [s]: how much of that time the reader was stalled (see the class)."""
        elapsed = max(0.0, now - self._last)
        if stalled > 0.0:
            if now >= self._extra_until:
                self._extra = 0.0
            self._extra += min(stalled, elapsed) * self.rate
            self._extra_until = max(self._extra_until, now + max(stalled, MIN_EXTRA_S))
        elif self._extra and now >= self._extra_until:
            self._extra = 0.0
        cap = self.burst + self._extra
        self.tokens = min(cap, self.tokens + elapsed * self.rate)
        self._last = max(self._last, now)

    def allow(self, cost: float, now: float, stalled: float = 0.0) -> bool:
        """Take `cost` tokens if there are enough."""
        self.refill(now, stalled)
        if self.tokens < cost:
            return False
        self.tokens -= cost
        return True


class ErrorWindow:
    """Counts events in the last `window` seconds; `add` says when there are too many."""

    def __init__(self, max_events: int, window: float):
        self.max_events = max_events
        self.window = window
        self._times: deque[float] = deque()

    def add(self, now: float) -> bool:
        """Record one event; True when `max_events` or more lie within the window."""
        self._times.append(now)
        while self._times and self._times[0] <= now - self.window:
            self._times.popleft()
        return len(self._times) >= self.max_events

    def __len__(self) -> int:
        return len(self._times)


#: [s] the longest a frame may be taken to have waited in the socket (`SentClock`)
MAX_WAIT_S = 10.0


class SentClock:
    """When a client sent its Upstream batches, on the server's clock, from their steps.

    A server that reads a connection late (its loop slow, then fast again, or stalled)
    reads what the client sent meanwhile together: counted at reading, that is a burst
    of the server's own making. A client numbers its steps consecutively at the room's
    step `h`, so batch `first_step` k was sent at about `anchor + k h`, where `anchor` is
    the earliest `now - k h` seen (the batch that waited least). `sent(now, k)` is that
    time, never later than `now` (a client claiming steps ahead earns nothing), and not
    more than MAX_WAIT_S before it (a step counter that jumped back re-anchors); a frame
    without steps (Ping, Bye) is taken to have waited as long as the last batch did.
    The rate limits count each frame at that time: a backlog refills the buckets as it
    was sent, while a flood, whatever its steps say, gets no more than the wall time.
    """

    def __init__(self, h: float) -> None:
        self.h = h
        self._anchor: float | None = None
        self._wait = 0.0  # how long the last batch waited [s]

    def sent(self, now: float, step: int | None) -> float:
        if step is not None:
            x = now - step * self.h
            if self._anchor is None or x < self._anchor or x - self._anchor > MAX_WAIT_S:
                self._anchor = x
            self._wait = now - (self._anchor + step * self.h)
        return now - self._wait
