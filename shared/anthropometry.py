"""Segment mass fractions of the human body.

From de Leva, P. (1996), "Adjustments to Zatsiorsky-Seluyanov's segment
inertia parameters", Journal of Biomechanics 29(9), 1223-1230, Table 4
(male): head 6.94 %, upper trunk 15.96 %, middle trunk 16.33 %, lower trunk
11.17 %, upper arm 2.71 %, forearm 1.62 %, hand 0.61 %, thigh 14.16 %,
shank 4.33 %, foot 1.37 %.

Pliant's bones split some of those segments: the middle trunk in halves
over spine and chest, the upper trunk over upperChest and the two clavicle
bones (0.5 % each), the head segment over neck (1.2 %) and head, the foot
over foot (80 %) and toes (20 %). A bone that a skeleton lacks hands its
share to its nearest present ancestor, so the total is always 100 %.
"""

from __future__ import annotations

from types import MappingProxyType

from pliant.shared.skeleton import BONE_PARENTS, Skeleton

_LEFT_RIGHT = {
    "Shoulder": 0.50,
    "UpperArm": 2.71,
    "LowerArm": 1.62,
    "Hand": 0.61,
    "UpperLeg": 14.16,
    "LowerLeg": 4.33,
    "Foot": 1.37 * 0.8,
    "Toes": 1.37 * 0.2,
}

#: Percent of total body mass per bone; sums to 100.
MASS_PERCENT = MappingProxyType(
    {
        "hips": 11.17,
        "spine": 16.33 / 2,
        "chest": 16.33 / 2,
        "upperChest": 15.96 - 2 * 0.50,
        "neck": 1.2,
        "head": 6.94 - 1.2,
        **{f"left{k}": v for k, v in _LEFT_RIGHT.items()},
        **{f"right{k}": v for k, v in _LEFT_RIGHT.items()},
    }
)


def segment_masses(skeleton: Skeleton, total_mass: float) -> dict[str, float]:
    """Mass [kg] of each bone of `skeleton`, summing exactly to total_mass."""
    share = {name: 0.0 for name in skeleton.names}
    for bone, pct in MASS_PERCENT.items():
        target: str | None = bone
        while target is not None and target not in share:
            target = BONE_PARENTS[target]
        if target is None:  # pragma: no cover - hips is required
            raise AssertionError("hips missing")
        share[target] += pct
    scale = total_mass / sum(share.values())
    return {name: pct * scale for name, pct in share.items()}
