"""`pliant fuzz`: mutated frames against a real server with a witness player."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any


def register(sub: Any) -> None:
    p = sub.add_parser("fuzz", help="fuzz a server with mutated frames (JSON and a plot)")
    p.add_argument("--messages", type=int, default=100_000)
    p.add_argument("--server", default=None, help="http://HOST:PORT (default: start one)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument(
        "--seconds",
        type=float,
        default=None,
        help="stop the attack after this many seconds if --messages are not sent by then",
    )
    p.add_argument("--out", type=Path, default=Path("out/fuzz"))
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    from pliant.bench.fuzz import run as run_fuzz

    rep = run_fuzz(args.out, args.messages, args.server, args.seed, args.seconds)
    w = rep["witness"]
    print(
        f"{rep['messages']} messages over {rep['connections']} connections in "
        f"{rep['attack_s']:.0f} s ({rep['messages_per_s']:.0f} a second, stopped by "
        f"{rep['stopped_by']}): crashes {rep['crashes']}, NaN seen by the witness "
        f"{w['nonfinite_snapshots']}"
    )
    print(
        f"witness fidelity before {w['fidelity_before_rad']} rad, during "
        f"{w['fidelity_during_rad']} rad; server RSS {rep['rss_mb_before']} -> "
        f"{rep['rss_mb_after']} MB"
    )
    print(f"wrote {args.out / 'fuzz.json'} and {args.out / 'fuzz.png'}")
    return 0 if rep["crashes"] == 0 and w["nonfinite_snapshots"] == 0 else 1
