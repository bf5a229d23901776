"""The `pliant` command: one entry point for the benchmarks, the server and the clients.

Subcommands live in their own modules and are imported only when used, so
that `pliant --help` is quick and a server without a display never loads
client code.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
from collections.abc import Sequence

from pliant.shared.errors import PliantError


def _setup_gl() -> None:
    # MuJoCo picks its GL backend at import: offscreen unless a display exists.
    if not os.environ.get("DISPLAY"):
        os.environ.setdefault("MUJOCO_GL", "osmesa")
        os.environ.setdefault("PYOPENGL_PLATFORM", os.environ["MUJOCO_GL"])


def build_parser() -> argparse.ArgumentParser:
    from pliant.cli import bench

    parser = argparse.ArgumentParser(
        prog="pliant", description="Pliant: physically responsive avatars."
    )
    sub = parser.add_subparsers(dest="command", required=True)
    bench.register(sub)
    # imported eagerly: a missing dependency is an install error, said at once, never a
    # subcommand that silently disappears from --help
    for name in ("server", "client", "bot", "demo", "avatar", "record", "load", "fuzz"):
        module = importlib.import_module(f"pliant.cli.{name}")
        module.register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    _setup_gl()
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        result: int = args.run(args)
        return result
    except PliantError as e:
        print(f"pliant: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    raise SystemExit(main())
