"""`pliant bench ...`: the benchmarks; each writes JSON and a plot into --out."""

from __future__ import annotations

import argparse
import importlib
import json
from pathlib import Path
from typing import Any


def register(sub: Any) -> None:
    p = sub.add_parser("bench", help="run a benchmark (writes JSON and PNG)")
    bs = p.add_subparsers(dest="bench", required=True)

    t = bs.add_parser("tracking", help="the paper's Fig. 3: right shoulder on the 5 m/s sweep")
    t.add_argument("--out", type=Path, default=Path("out/tracking"))
    t.add_argument("--hand-speed", type=float, default=5.0, help="[m/s]")
    t.set_defaults(run=_tracking)

    c = bs.add_parser("contact", help="the paper's contact situations under the four methods")
    c.add_argument("--out", type=Path, default=Path("out/contact"))
    c.add_argument("--situations", nargs="*", default=None, help="subset, e.g. hit hug")
    c.add_argument("--no-frames", action="store_true", help="skip the rendered pictures")
    c.set_defaults(run=_contact)

    mo = bs.add_parser("motion", help="real clips with the floor: tracking, feet, flips")
    mo.add_argument("--out", type=Path, default=Path("out/motion"))
    mo.add_argument("--clip", type=Path, action="append", default=[], help="BVH or DeepMimic")
    mo.add_argument("--only", action="store_true", help="run the --clip files alone")
    mo.add_argument("--seconds", type=float, default=None, help="cap each clip [s]")
    mo.add_argument("--no-frames", action="store_true", help="skip the rendered pictures")
    mo.set_defaults(run=_motion)

    cl = bs.add_parser("client", help="the performer's client loop per input kind vs real time")
    cl.add_argument("--out", type=Path, default=Path("out/client"))
    cl.add_argument("--seconds", type=float, default=4.0, help="motion per input kind [s]")
    cl.add_argument("--kinds", nargs="*", default=None, help="subset of clip bvh vmc threepoint")
    cl.add_argument("--bvh", type=Path, default=None, help="the BVH file (default: CMU 131_01)")
    cl.add_argument("--compare", action="store_true", help="also run each kind sampled per step")
    cl.set_defaults(run=_client)

    co = bs.add_parser("codec", help="CPU time of the wire codec per Upstream batch and Snapshot")
    co.add_argument("--out", type=Path, default=Path("out/codec"))
    co.add_argument("--rounds", type=int, default=15, help="passes over each stream")
    co.add_argument("--stream", type=Path, default=None, help="recorded stream (.npz) to reuse")
    co.add_argument("--baseline", type=Path, default=None, help="an earlier codec.json")
    co.set_defaults(run=_codec)

    tb = bs.add_parser("tables", help="print the README's tables from the benchmarks' JSON files")
    tb.add_argument("--out", type=Path, default=Path("out"))
    tb.set_defaults(run=_tables)

    for name in ("server", "room", "browser", "avatars"):  # a missing dependency fails here
        module = importlib.import_module(f"pliant.bench.{name}_cli")
        module.register(bs)


def _tables(args: argparse.Namespace) -> int:
    from pliant.bench.tables import tables

    for name, text in tables(args.out).items():
        print(f"## {name}\n\n{text}\n")
    return 0


def _codec(args: argparse.Namespace) -> int:
    from pliant.bench.codec import run, table

    report = run(args.out, args.rounds, stream_file=args.stream, baseline=args.baseline)
    print(table(report))
    print(f"wrote {args.out / 'codec.json'} and {args.out / 'codec.png'}")
    return 0


def _tracking(args: argparse.Namespace) -> int:
    from pliant.bench.tracking import run

    report = run(args.out, args.hand_speed)
    _table(report["methods"], ["lag_ms", "overshoot_deg", "settle_s", "rms_deg"])
    print(f"wrote {args.out / 'tracking.json'} and {args.out / 'tracking.png'}")
    return 0


def _client(args: argparse.Namespace) -> int:
    from pliant.bench.client import BVH, KINDS, run

    kinds = tuple(args.kinds) if args.kinds else KINDS
    report = run(args.out, args.seconds, kinds, bvh=args.bvh or BVH, compare=args.compare)
    rows: dict[str, dict[str, Any]] = {}
    for kind, r in report["inputs"].items():
        if "per_step" in r:
            rows[f"{kind}/step"] = _client_row(r["per_step"])
        rows[kind] = _client_row(r)
    _table(rows, ["realtime_factor", "input", "pose_to_qpos", "tracker", "driver", "encode"])
    print(f"(ms per step; vmc_parse in client.json)\nwrote {args.out / 'client.json'}")
    return 0


def _client_row(r: dict[str, Any]) -> dict[str, Any]:
    return {"realtime_factor": r["realtime_factor"], **r["split_ms_per_step"]}


def _motion(args: argparse.Namespace) -> int:
    from pliant.bench.motion import default_clips, file_clip, run
    from pliant.shared.errors import ConfigError

    for p in args.clip:
        if not p.is_file():
            raise ConfigError(f"--clip {p}: no such file")
    clips = ([] if args.only else default_clips()) + [file_clip(p) for p in args.clip]
    report = run(args.out, clips, args.seconds, frames=not args.no_frames)
    cols = ["resets", "ff_clamped_steps", "fidelity_rad_rms", "rms_deg", "max_deg"]
    cols += ["max_target_jump_rad", "sole_min_mm", "sole_max_mm", "slip_mm_s", "target_slip_mm_s"]
    for name, methods in report["clips"].items():
        print(f"\n{name}")
        _table(methods, cols)
    print(f"\nwrote {args.out / 'motion.json'} and {args.out / 'motion.png'}")
    return 0


def _contact(args: argparse.Namespace) -> int:
    from pliant.bench.contact import run
    from pliant.client.situations import SITUATIONS
    from pliant.shared.errors import ConfigError

    names = args.situations
    for n in names or []:
        if n not in SITUATIONS:
            raise ConfigError(f"unknown situation {n!r}; choose from {sorted(SITUATIONS)}")
    report = run(args.out, names, frames=not args.no_frames)
    for name, methods in report["situations"].items():
        print(f"\n{name}")
        _table(methods, ["max_penetration_mm", "deflection_mm", "recovery_s", "object_peak_speed"])
    print(f"\nwrote {args.out / 'contact.json'}")
    return 0


def _table(rows: dict[str, dict[str, Any]], cols: list[str]) -> None:
    cols = [c for c in cols if any(c in r for r in rows.values())]
    print(f"{'method':<12}" + "".join(f"{c:>20}" for c in cols))
    for name, r in rows.items():
        cells = []
        for c in cols:
            v = r.get(c)
            text = "-" if v is None else (f"{v:.3g}" if isinstance(v, float) else json.dumps(v))
            cells.append(f"{text:>20}")
        print(f"{name:<12}" + "".join(cells))
