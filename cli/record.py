"""`pliant record ...`: start and stop a room's recording on a server, export a recording."""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path
from typing import Any

from pliant.shared.errors import ConfigError


def register(sub: Any) -> None:
    p = sub.add_parser("record", help="record a room's motion; export a recording as BVH")
    rs = p.add_subparsers(dest="record", required=True)

    s = rs.add_parser("start", help="start recording a room (POST /rooms/R/recordings)")
    s.add_argument("--server", default="http://127.0.0.1:8000")
    s.add_argument("--room", required=True)
    s.add_argument("--name", default=None, help="file name without suffix (default: generated)")
    s.set_defaults(run=_start)

    t = rs.add_parser("stop", help="stop a recording (DELETE /rooms/R/recordings/ID)")
    t.add_argument("--server", default="http://127.0.0.1:8000")
    t.add_argument("--room", required=True)
    t.add_argument("id")
    t.set_defaults(run=_stop)

    e = rs.add_parser("export", help="one avatar's simulated motion from a recording file")
    e.add_argument("file", type=Path)
    e.add_argument("--player", required=True, help="player name or id")
    e.add_argument("--format", choices=("bvh",), default="bvh")
    e.add_argument("--out", type=Path, default=None, help="default: FILE with .PLAYER.bvh")
    e.set_defaults(run=_export)


def _headers() -> dict[str, str]:
    key = os.environ.get("PLIANT_ADMIN_KEY")
    return {"X-Admin-Key": key} if key else {}


def _call(method: str, url: str, body: dict[str, Any] | None = None) -> Any:
    import httpx

    try:
        r = httpx.request(method, url, json=body, headers=_headers(), timeout=30.0)
    except httpx.HTTPError as e:
        raise ConfigError(f"cannot reach {url}: {e}") from None
    if r.status_code >= 400:
        raise ConfigError(f"{method} {url}: {r.status_code} {r.text}")
    return r.json()


def _start(args: argparse.Namespace) -> int:
    body = {"name": args.name} if args.name else None
    print(json.dumps(_call("POST", f"{args.server}/rooms/{args.room}/recordings", body), indent=2))
    return 0


def _stop(args: argparse.Namespace) -> int:
    url = f"{args.server}/rooms/{args.room}/recordings/{args.id}"
    print(json.dumps(_call("DELETE", url), indent=2))
    return 0


def _export(args: argparse.Namespace) -> int:
    from pliant.client.export_bvh import export_bvh

    out = args.out or args.file.with_suffix(f".{args.player}.bvh")
    frames, warnings = export_bvh(args.file, args.player, out)
    for w in warnings:
        print(f"pliant: warning: {w}", file=sys.stderr)
    print(f"wrote {out} ({frames} frames)")
    return 0
