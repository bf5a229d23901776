"""`pliant bench browser` registration."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any


def register(bs: Any) -> None:
    p = bs.add_parser(
        "browser", help="the performer page in headless Chromium: tracker, torques, frame time"
    )
    p.add_argument("--out", type=Path, default=Path("out/browser"))
    p.add_argument("--seconds", type=float, default=20.0, help="[s] of motion for the fidelity")
    p.add_argument("--avatars", type=int, default=32, help="avatars in view for the frame time")
    p.add_argument("--frames", type=int, default=300)
    p.set_defaults(run=_run)


def _run(args: argparse.Namespace) -> int:
    from pliant.bench.browser import run

    report = run(args.out, args.seconds, args.avatars, args.frames)
    keys = [
        *report["targets"],
        "wasm_tracker_rtf_main_thread",
        "frame_script_ms_p50",
        "frame_script_ms_p95_main_thread",
        "frame_render_ms_p95",
        "frame_total_ms_p95",
        "render_share",
        "upstream_kB_s",
        "met",
    ]
    print(json.dumps({k: report[k] for k in keys}, indent=2))
    print(f"wrote {args.out / 'browser.json'} and {args.out / 'browser.png'}")
    return 0
