"""`pliant bench avatars`: registered by cli/bench.py."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any


def register(sub: Any) -> None:
    p = sub.add_parser("avatars", help="VRM avatars: colliders, mass, and two of them touching")
    p.add_argument("--out", type=Path, default=Path("out/avatars"))
    p.add_argument(
        "--files", type=Path, nargs="*", default=None, help="VRM files (default: both shared)"
    )
    p.set_defaults(run=_run)


def _run(args: argparse.Namespace) -> int:
    from pliant.bench.avatars import DEFAULT_FILES, run

    report = run(args.out, tuple(args.files) if args.files else DEFAULT_FILES)
    cols = ["bones", "mass_kg", "collider_volume_ratio", "max_protrusion_mm", "build_ms"]
    print(f"{'avatar':<18}" + "".join(f"{c:>24}" for c in cols))
    for name, r in report["avatars"].items():
        print(f"{name:<18}" + "".join(f"{'-' if r[c] is None else r[c]!s:>24}" for c in cols))
    for sit, r in report["pairs"].items():
        d = r["default"]
        print(
            f"{sit}: {r['actor']} on {r['other']}: penetration {r['penetration_mm']} mm, "
            f"recovery {r['recovery_s']} s (default pair: {d['penetration_mm']} mm, "
            f"{d['recovery_s']} s)"
        )
    print(f"wrote {args.out / 'avatars.json'}")
    return 0
