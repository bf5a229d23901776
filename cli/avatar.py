"""`pliant avatar show FILE.vrm --out DIR`: what Pliant makes of a VRM file."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any


def register(sub: Any) -> None:
    p = sub.add_parser("avatar", help="VRM avatars: inspect what Pliant builds from a file")
    av = p.add_subparsers(dest="avatar", required=True)
    s = av.add_parser("show", help="bones, mass, colliders; a picture of colliders over the mesh")
    s.add_argument("file", type=Path, help="a .vrm file (VRM 0.x or 1.0)")
    s.add_argument("--out", type=Path, default=Path("out/avatar"))
    s.add_argument(
        "--mass", default=None, help="total mass [kg], or 'height' (50 kg scaled by height^3)"
    )
    s.set_defaults(run=_show)


def mass_arg(text: str | None) -> float | str | None:
    """--mass as given: None, 'height' or kilograms (ConfigError otherwise)."""
    from pliant.shared.errors import ConfigError

    if text is None or text == "height":
        return text
    try:
        return float(text)
    except ValueError:
        raise ConfigError(f"--mass {text!r}: give kilograms or 'height'") from None


def _show(args: argparse.Namespace) -> int:
    from pliant.shared.avatar import build_avatar
    from pliant.shared.vrm import read_vrm, vrm_description
    from pliant.shared.vrm.picture import draw

    vrm = read_vrm(str(args.file))
    desc = vrm_description(vrm, mass_arg(args.mass))
    model = build_avatar(desc)
    print(f"{vrm.source}: VRM {vrm.version}, {vrm.skeleton.height:.3f} m, {desc.total_mass} kg")
    print(f"bones ({len(vrm.mapped)}): {' '.join(vrm.mapped)}")
    if vrm.synthesized:
        print(f"placed between neighbours: {' '.join(vrm.synthesized)}")
    fitted = "fitted to the skin" if desc.colliders else "from the bones (no skin)"
    print(f"colliders: {fitted}; model hash {model.hash[:16]}")
    path = args.out / f"{Path(vrm.source).stem}_colliders.png"
    draw(model, vrm.mesh, path, f"{vrm.source}: colliders ({fitted})")
    print(f"wrote {path}")
    return 0
