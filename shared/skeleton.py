"""The humanoid skeleton: VRM 1.0 humanoid bone names, bone offsets, rest pose.

Conventions used everywhere in Pliant (MuJoCo's world frame):

- +X is the avatar's forward, +Y its left, +Z up. Lengths in metres.
- The rest pose is a T pose: arms straight out along +/-Y, legs straight
  down, feet flat and pointing +X.
- Every bone frame is aligned with the world axes at the rest pose. A pose
  is therefore a set of local rotations, one per bone, each relative to the
  parent bone's frame, all identity at the rest pose.

The default skeleton is an adult of 1.6 m. Other skeletons (from BVH, VRM)
are expressed with the same bone names and may omit optional bones.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from pliant.shared.errors import SkeletonError

Vec3 = npt.NDArray[np.float64]

#: Bones in topological order (every parent precedes its children), with parents.
BONE_PARENTS: dict[str, str | None] = {
    "hips": None,
    "spine": "hips",
    "chest": "spine",
    "upperChest": "chest",
    "neck": "upperChest",
    "head": "neck",
    "leftShoulder": "upperChest",
    "leftUpperArm": "leftShoulder",
    "leftLowerArm": "leftUpperArm",
    "leftHand": "leftLowerArm",
    "rightShoulder": "upperChest",
    "rightUpperArm": "rightShoulder",
    "rightLowerArm": "rightUpperArm",
    "rightHand": "rightLowerArm",
    "leftUpperLeg": "hips",
    "leftLowerLeg": "leftUpperLeg",
    "leftFoot": "leftLowerLeg",
    "leftToes": "leftFoot",
    "rightUpperLeg": "hips",
    "rightLowerLeg": "rightUpperLeg",
    "rightFoot": "rightLowerLeg",
    "rightToes": "rightFoot",
}
BONE_NAMES: tuple[str, ...] = tuple(BONE_PARENTS)

#: Bones a skeleton must have; the others may be missing (VRM allows it).
REQUIRED_BONES: frozenset[str] = frozenset(
    {
        "hips",
        "spine",
        "chest",
        "neck",
        "head",
        "leftUpperArm",
        "leftLowerArm",
        "leftHand",
        "rightUpperArm",
        "rightLowerArm",
        "rightHand",
        "leftUpperLeg",
        "leftLowerLeg",
        "leftFoot",
        "rightUpperLeg",
        "rightLowerLeg",
        "rightFoot",
    }
)


@dataclass(frozen=True)
class Bone:
    """One bone: where its joint sits relative to the parent's joint, at rest.

    Attributes:
        name: VRM humanoid bone name.
        parent: parent bone name, None for the hips.
        offset: (3,) joint position relative to the parent's joint [m]; for
            the hips, the position in the world at rest.
        tail: (3,) end of the bone relative to its own joint [m]: the next
            joint for inner bones, the tip (top of head, finger tips, toe tip)
            for leaves. Colliders are sized along it.
    """

    name: str
    parent: str | None
    offset: tuple[float, float, float]
    tail: tuple[float, float, float]


@dataclass(frozen=True)
class Skeleton:
    """A humanoid skeleton in rest (T) pose; bones in topological order."""

    bones: tuple[Bone, ...]
    height: float
    name: str = "default"
    _index: dict[str, int] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        index = {b.name: i for i, b in enumerate(self.bones)}
        if len(index) != len(self.bones):
            raise SkeletonError("skeleton has duplicate bone names")
        missing = REQUIRED_BONES - index.keys()
        if missing:
            raise SkeletonError(f"skeleton lacks required bones: {sorted(missing)}")
        for i, b in enumerate(self.bones):
            if b.name not in BONE_PARENTS:
                raise SkeletonError(f"unknown bone {b.name!r}: not a VRM humanoid bone name")
            if b.parent is not None and index.get(b.parent, len(self.bones)) >= i:
                raise SkeletonError(f"bone {b.name!r}: parent {b.parent!r} must come before it")
            values = (*b.offset, *b.tail)
            if not all(np.isfinite(v) for v in values):
                raise SkeletonError(f"bone {b.name!r}: offset or tail is not finite")
        if not 0.5 <= self.height <= 3.0:
            raise SkeletonError(f"skeleton height {self.height} m is outside [0.5, 3.0]")
        object.__setattr__(self, "_index", index)

    def __contains__(self, name: object) -> bool:
        return name in self._index

    def bone(self, name: str) -> Bone:
        try:
            return self.bones[self._index[name]]
        except KeyError:
            raise SkeletonError(f"unknown bone {name!r} in skeleton {self.name!r}") from None

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(b.name for b in self.bones)

    def rest_positions(self) -> dict[str, Vec3]:
        """World position of every joint at rest [m]."""
        pos: dict[str, Vec3] = {}
        for b in self.bones:
            off = np.asarray(b.offset, dtype=np.float64)
            pos[b.name] = off if b.parent is None else pos[b.parent] + off
        return pos

    def scaled(self, factor: float) -> Skeleton:
        """The same skeleton with every length multiplied by factor."""
        bones = tuple(
            Bone(
                b.name,
                b.parent,
                tuple(float(v) * factor for v in b.offset),  # type: ignore[arg-type]
                tuple(float(v) * factor for v in b.tail),  # type: ignore[arg-type]
            )
            for b in self.bones
        )
        return Skeleton(bones, self.height * factor, self.name)


def _mirror(v: tuple[float, float, float]) -> tuple[float, float, float]:
    return (v[0], -v[1], v[2])


def default_skeleton(height: float = 1.6) -> Skeleton:
    """An adult in T pose, proportions after Drillis & Contini (1966), scaled to height [m].

    Segment lengths as fractions of body height H (Winter, Biomechanics and
    Motor Control of Human Movement, Fig. 4.1): upper arm 0.186 H, forearm
    0.146 H, hand 0.108 H, thigh 0.245 H, shank 0.246 H, foot 0.152 H,
    shoulder width 0.259 H, hip width 0.191 H.
    """
    s = height / 1.6
    left: list[tuple[str, tuple[float, float, float], tuple[float, float, float]]] = [
        ("leftShoulder", (0.0, 0.02, 0.10), (0.0, 0.16, 0.0)),
        ("leftUpperArm", (0.0, 0.16, 0.0), (0.0, 0.298, 0.0)),
        ("leftLowerArm", (0.0, 0.298, 0.0), (0.0, 0.234, 0.0)),
        ("leftHand", (0.0, 0.234, 0.0), (0.0, 0.17, 0.0)),
        ("leftUpperLeg", (0.0, 0.085, -0.06), (0.0, 0.0, -0.38)),
        ("leftLowerLeg", (0.0, 0.0, -0.38), (0.0, 0.0, -0.37)),
        ("leftFoot", (0.0, 0.0, -0.37), (0.13, 0.0, -0.05)),
        ("leftToes", (0.13, 0.0, -0.05), (0.06, 0.0, 0.0)),
    ]
    spec: list[tuple[str, tuple[float, float, float], tuple[float, float, float]]] = [
        ("hips", (0.0, 0.0, 0.88), (0.0, 0.0, 0.08)),
        ("spine", (0.0, 0.0, 0.08), (0.0, 0.0, 0.12)),
        ("chest", (0.0, 0.0, 0.12), (0.0, 0.0, 0.12)),
        ("upperChest", (0.0, 0.0, 0.12), (0.0, 0.0, 0.16)),
        ("neck", (0.0, 0.0, 0.16), (0.0, 0.0, 0.08)),
        ("head", (0.0, 0.0, 0.08), (0.0, 0.0, 0.16)),
    ]
    spec += left[:4]
    spec += [("right" + n[4:], _mirror(o), _mirror(t)) for n, o, t in left[:4]]
    spec += left[4:]
    spec += [("right" + n[4:], _mirror(o), _mirror(t)) for n, o, t in left[4:]]
    bones = tuple(
        Bone(
            name,
            BONE_PARENTS[name],
            (off[0] * s, off[1] * s, off[2] * s),
            (tail[0] * s, tail[1] * s, tail[2] * s),
        )
        for name, off, tail in spec
    )
    return Skeleton(bones, height, "default")
