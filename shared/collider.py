"""A collider given in an avatar description: one primitive per bone, in the bone's frame.

The default avatar's colliders follow rules from its bones (avatar.py); an avatar read
from a mesh (VRM) brings colliders fitted to its skin instead. They travel in the
Hello as part of the description, so every field is checked here: a shape MuJoCo
knows, sizes and positions finite and within a human body's reach.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from pliant.shared.errors import SkeletonError

KINDS = ("capsule", "box", "sphere")
MIN_SIZE = 0.002  # [m] smallest radius or half extent
MAX_SIZE = 1.0  # [m] largest radius or half extent
MAX_REACH = 2.0  # [m] largest |coordinate| of a position or an end point


def _numbers(v: Any, n: int, what: str) -> tuple[float, ...]:
    if not isinstance(v, list | tuple) or len(v) != n:
        raise SkeletonError(f"{what} needs {n} numbers")
    out = tuple(float(x) for x in v)
    if not all(math.isfinite(x) and abs(x) <= MAX_REACH for x in out):
        raise SkeletonError(f"{what} must be finite and within {MAX_REACH} m")
    return out


@dataclass(frozen=True)
class Collider:
    """One bone's collider [m], in the bone's rest frame (its joint at the origin).

    Attributes:
        bone: the bone it belongs to.
        kind: "capsule" (size[0] the radius, between the two points of `fromto`),
            "box" (size: half extents, centred at `pos`) or "sphere" (size[0], at `pos`).
        size: (3,) as MuJoCo's geom size (unused entries 0).
        pos: (3,) centre of a box or sphere.
        fromto: (6,) the end points of a capsule's segment.
    """

    bone: str
    kind: str
    size: tuple[float, float, float]
    pos: tuple[float, float, float] = (0.0, 0.0, 0.0)
    fromto: tuple[float, float, float, float, float, float] | None = None

    def __post_init__(self) -> None:
        what = f"collider of {self.bone!r}"
        if self.kind not in KINDS:
            raise SkeletonError(f"{what}: kind {self.kind!r} is not one of {KINDS}")
        used = {"capsule": 1, "sphere": 1, "box": 3}[self.kind]
        _numbers(self.size, 3, f"{what}: size")
        _numbers(self.pos, 3, f"{what}: pos")
        if not all(MIN_SIZE <= s <= MAX_SIZE for s in self.size[:used]):
            raise SkeletonError(f"{what}: sizes must lie in [{MIN_SIZE}, {MAX_SIZE}] m")
        if (self.kind == "capsule") != (self.fromto is not None):
            raise SkeletonError(f"{what}: a capsule, and only a capsule, has fromto")
        if self.fromto is not None:
            _numbers(self.fromto, 6, f"{what}: fromto")

    def geom(self) -> dict[str, Any]:
        """MuJoCo geom attributes (as avatar.py's rules give them)."""
        g: dict[str, Any] = {"type": self.kind, "size": list(self.size)}
        if self.fromto is not None:
            g["fromto"] = list(self.fromto)
        else:
            g["pos"] = list(self.pos)
        return g

    def to_dict(self) -> dict[str, Any]:
        d: dict[str, Any] = {"bone": self.bone, "kind": self.kind, "size": list(self.size)}
        if self.fromto is not None:
            d["fromto"] = list(self.fromto)
        else:
            d["pos"] = list(self.pos)
        return d

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> Collider:
        if not isinstance(d, Mapping):
            raise SkeletonError("a collider must be a map")
        try:
            bone, kind = str(d["bone"]), str(d["kind"])
        except KeyError as e:
            raise SkeletonError(f"a collider lacks {e}") from None
        what = f"collider of {bone!r}"
        try:
            size = _numbers(d.get("size"), 3, f"{what}: size")
            pos = _numbers(d.get("pos", (0.0, 0.0, 0.0)), 3, f"{what}: pos")
            fromto = d.get("fromto")
            ft = None if fromto is None else _numbers(fromto, 6, f"{what}: fromto")
        except (TypeError, ValueError) as e:
            if isinstance(e, SkeletonError):
                raise
            raise SkeletonError(f"{what}: {e}") from None
        return cls(bone, kind, size, pos, ft)  # type: ignore[arg-type]
