"""The `pliant` command's parser: every subcommand is there, and a broken install says so."""

from __future__ import annotations

import sys

import pytest

from pliant.cli.main import build_parser


def _choices(parser: object) -> set[str]:
    sub = next(a for a in parser._actions if a.dest in ("command", "bench"))  # type: ignore[attr-defined]
    return set(sub.choices)


def test_every_subcommand_is_registered() -> None:
    parser = build_parser()
    assert _choices(parser) == {
        "bench",
        "server",
        "client",
        "bot",
        "demo",
        "avatar",
        "record",
        "load",
        "fuzz",
    }
    bench = parser._subparsers._group_actions[0].choices["bench"]  # type: ignore[union-attr]
    assert _choices(bench) == {
        "tracking",
        "contact",
        "tables",
        "server",
        "room",
        "motion",
        "browser",
        "avatars",
        "client",
        "codec",
    }


@pytest.mark.parametrize("module", ["pliant.cli.demo", "pliant.bench.room_cli"])
def test_a_subcommand_that_cannot_be_imported_fails_loudly(
    module: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setitem(sys.modules, module, None)  # as if a dependency were missing
    with pytest.raises(ModuleNotFoundError, match=module):
        build_parser()
