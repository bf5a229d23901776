"""Who may open a WebSocket: per-address connection rates and a cap on open handshakes.

One client reconnecting in a loop must not take the service from everyone else: each
address gets a token bucket of connections (`ServerConfig.connections_per_s`, burst
`connection_burst`), checked before the upgrade, so a refused attempt costs one HTTP
response; and at most `max_handshakes` connections may wait for their answer (Welcome
or Refuse) at once, each for at most `HELLO_TIMEOUT_S` (session.py). Time is passed in
[s]; nothing here reads a clock.
"""

from __future__ import annotations

from pliant.shared.protocol.limits import TokenBucket

#: Addresses remembered at most; beyond it, the ones with full buckets are forgotten.
MAX_ADDRESSES = 4096


class ConnectionGate:
    """Admission of new connections (the asyncio side only: not thread-safe)."""

    def __init__(self, per_s: float, burst: float, max_handshakes: int) -> None:
        self.per_s = per_s
        self.burst = burst
        self.max_handshakes = max_handshakes
        self.handshakes = 0  # connections admitted and not yet answered
        self.refused = 0  # connections refused by either rule
        self._buckets: dict[str, TokenBucket] = {}
        self._logged: dict[str, float] = {}

    def worth_logging(self, address: str, now: float, every_s: float = 60.0) -> bool:
        """Whether a refusal of `address` should be logged (once per `every_s` [s])."""
        last = self._logged.get(address)
        if last is not None and now - last < every_s:
            return False
        if len(self._logged) >= MAX_ADDRESSES:
            self._logged.clear()
        self._logged[address] = now
        return True

    def admit(self, address: str, now: float) -> str | None:
        """Take one connection from `address` at `now` [s]. -> None if it may go on, else
        why not (for the log and the close reason)."""
        bucket = self._buckets.get(address)
        if bucket is None:
            if len(self._buckets) >= MAX_ADDRESSES:
                self._forget(now)
            bucket = self._buckets[address] = TokenBucket(self.per_s, self.burst, now)
        if not bucket.allow(1.0, now):
            self.refused += 1
            return f"too many connections from {address} (at most {self.per_s:g} a second)"
        if self.handshakes >= self.max_handshakes:
            self.refused += 1
            return f"the server is busy ({self.max_handshakes} handshakes under way)"
        self.handshakes += 1
        return None

    def answered(self) -> None:
        """One admitted connection got its Welcome or Refuse (or went away first)."""
        self.handshakes = max(0, self.handshakes - 1)

    def _forget(self, now: float) -> None:
        for address, bucket in list(self._buckets.items()):
            bucket.refill(now)
            if bucket.tokens >= bucket.burst:
                del self._buckets[address]
        while len(self._buckets) >= MAX_ADDRESSES:  # all busy: forget the oldest
            self._buckets.pop(next(iter(self._buckets)))
