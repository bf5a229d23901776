"""`pliant bench room` registration."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any


def register(bs: Any) -> None:
    p = bs.add_parser(
        "room", help="real server + real bots over loopback: penetration, fidelity, latency, bytes"
    )
    p.add_argument(
        "--bots",
        type=int,
        default=2,
        help="up to 2: bots that track live (the scenario's roles); more: bots that replay "
        "a recorded Upstream stream on a grid (bench/room_replay.py)",
    )
    p.add_argument("--scenario", default="hug")
    p.add_argument("--seconds", type=float, default=10.0)
    p.add_argument("--out", type=Path, default=Path("out/room"))
    p.set_defaults(run=_run)


def _run(args: argparse.Namespace) -> int:
    from pliant.bench.room import run

    report = run(args.out, args.bots, args.scenario, args.seconds)
    print(json.dumps({k: v for k, v in report.items() if k != "budgets"}, indent=2))
    print(
        f"wrote {args.out / 'room.json'}"
        + ("" if args.bots > 2 else f" and {args.out / 'room.png'}")
    )
    return 0
