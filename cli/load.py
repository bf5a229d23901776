"""`pliant load`: replaying bots against a running server; writes load.json and load.png."""

from __future__ import annotations

import argparse
import os
from pathlib import Path
from typing import Any


def register(sub: Any) -> None:
    p = sub.add_parser("load", help="load-test a server with replaying bots (JSON and a plot)")
    p.add_argument("--server", default="http://127.0.0.1:8000", help="http://HOST:PORT")
    p.add_argument("--room", default="load", help="created (scene empty) if missing")
    p.add_argument("--bots", type=int, default=16)
    p.add_argument("--ramp", type=float, default=10.0, help="[s] over which the bots join")
    p.add_argument("--duration", type=float, default=60.0, help="[s] of the whole run")
    p.add_argument("--motion", default="clip:punch", help="what the bots replay (input spec)")
    p.add_argument("--out", type=Path, default=Path("out/load"))
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    from pliant.bench.load import LoadConfig
    from pliant.bench.load import run as run_load

    cfg = LoadConfig(
        args.server,
        args.room,
        args.bots,
        args.ramp,
        args.duration,
        args.motion,
        admin_key=os.environ.get("PLIANT_ADMIN_KEY"),
    )
    rep = run_load(cfg, args.out)
    lat, srv, soak = rep["latency_ms"], rep["server"], rep["soak"]
    print(f"players max {rep['players_max']}, latency p50 {lat['p50']} ms p99 {lat['p99']} ms")
    print(
        f"snapshots {rep['snapshot_rate_hz']['mean']:.1f} Hz mean, gaps {rep['gaps']}, "
        f"errors {rep['errors']}, reconnects {rep['reconnects']}, resets {srv['resets']}"
    )
    print(
        f"tick lateness p99.9 {srv['tick_lateness_p999_ms']} ms (floor "
        f"{rep['floor']['lateness_p999_ms']} ms); RSS growth after 5 min: "
        f"{soak['rss_growth_after_5min_pct']} % ({soak['rss_growth_note']})"
    )
    print(f"within target: {rep['within_target']}")
    print(f"wrote {args.out / 'load.json'} and {args.out / 'load.png'}")
    return 0
