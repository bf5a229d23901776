"""Join tokens and the admin key."""

from __future__ import annotations

import hmac
import secrets
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

#: The longest a join token may live [s] (30 days); tokens without a lifetime never expire.
MAX_TOKEN_TTL_S = 30 * 24 * 3600.0


@dataclass(frozen=True)
class _Grant:
    player_name: str
    expires: float | None  # [clock s]; None: until revoked


class Tokens:
    """Join tokens of one room: issued under the admin key, each good for one player
    name, until it expires (if it was given a lifetime) or is revoked. A token is
    checked when a player joins: revoking it does not remove a player already in."""

    def __init__(self, clock: Callable[[], float] = time.monotonic) -> None:
        self._grants: dict[str, _Grant] = {}
        self._lock = threading.Lock()
        self._clock = clock

    def issue(self, player_name: str, ttl_s: float | None = None) -> str:
        """A new token for `player_name`, good for `ttl_s` seconds (None: until revoked)."""
        if ttl_s is not None and not 0.0 < ttl_s <= MAX_TOKEN_TTL_S:
            raise ValueError(f"a token's lifetime must be in (0, {MAX_TOKEN_TTL_S}] s, not {ttl_s}")
        token = secrets.token_urlsafe(24)
        now = self._clock()
        with self._lock:
            self._prune(now)
            self._grants[token] = _Grant(player_name, None if ttl_s is None else now + ttl_s)
        return token

    def check(self, token: str | None, player_name: str) -> bool:
        if not token:
            return False
        now = self._clock()
        with self._lock:
            grant = self._grants.get(token)
            if grant is not None and grant.expires is not None and now >= grant.expires:
                del self._grants[token]
                grant = None
        return grant is not None and hmac.compare_digest(grant.player_name, player_name)

    def revoke(self, token: str) -> bool:
        """Withdraw a token. -> whether it was known (and not yet expired)."""
        now = self._clock()
        with self._lock:
            self._prune(now)
            return self._grants.pop(token, None) is not None

    def __len__(self) -> int:
        """Tokens outstanding (not expired, not revoked)."""
        with self._lock:
            self._prune(self._clock())
            return len(self._grants)

    def _prune(self, now: float) -> None:
        dead = [t for t, g in self._grants.items() if g.expires is not None and now >= g.expires]
        for t in dead:
            del self._grants[t]


def admin_ok(configured: str | None, given: str | None) -> bool:
    """Whether a request may use the admin API (open when no key is configured)."""
    if configured is None:
        return True
    return given is not None and hmac.compare_digest(configured, given)
