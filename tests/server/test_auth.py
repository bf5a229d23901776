"""Join tokens: one player name each, a lifetime if given, revocable; the admin key."""

from __future__ import annotations

import pytest

from pliant.server.auth import MAX_TOKEN_TTL_S, Tokens, admin_ok


class _Clock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def test_a_token_is_good_for_its_player_name_only() -> None:
    tokens = Tokens()
    t = tokens.issue("ada")
    assert tokens.check(t, "ada")
    assert not tokens.check(t, "bob")
    assert not tokens.check(None, "ada") and not tokens.check("", "ada")
    assert not tokens.check("x" * 32, "ada")


def test_a_token_with_a_lifetime_expires() -> None:
    clock = _Clock()
    tokens = Tokens(clock)
    short, forever = tokens.issue("ada", ttl_s=10.0), tokens.issue("ada")
    clock.t += 9.9
    assert tokens.check(short, "ada") and len(tokens) == 2
    clock.t += 0.1
    assert not tokens.check(short, "ada")
    assert tokens.check(forever, "ada")
    assert len(tokens) == 1  # the expired one is gone, not kept forever


def test_a_revoked_token_is_refused() -> None:
    tokens = Tokens()
    t = tokens.issue("ada")
    assert tokens.revoke(t)
    assert not tokens.check(t, "ada")
    assert not tokens.revoke(t)  # unknown now


@pytest.mark.parametrize("ttl", [0.0, -1.0, MAX_TOKEN_TTL_S * 2, float("nan")])
def test_a_lifetime_out_of_range_is_refused(ttl: float) -> None:
    with pytest.raises(ValueError, match="lifetime"):
        Tokens().issue("ada", ttl_s=ttl)


def test_the_admin_key() -> None:
    assert admin_ok(None, None)  # no key configured: open
    assert admin_ok("secret-key", "secret-key")
    assert not admin_ok("secret-key", None) and not admin_ok("secret-key", "other")
