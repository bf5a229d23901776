"""Default maps from common motion-capture joint names to VRM humanoid bone names.

Three naming schemes are known; `default_mapping` picks one from the names a
file actually uses:

- CMU "cgspeed" BVH (Hips, LHipJoint, LeftHip, LeftKnee, LeftAnkle, LeftToe,
  lowerback, Chest, Chest2, lowerneck, Neck, Head, LeftCollar, LeftShoulder,
  LeftElbow, LeftWrist, ...): its LeftShoulder is the upper arm.
- CMU ASF-style BVH (Hips, LHipJoint, LeftUpLeg, LeftLeg, LeftFoot,
  LeftToeBase, LowerBack, Spine, Spine1, Neck, Neck1, Head, LeftShoulder,
  LeftArm, LeftForeArm, LeftHand, ...).
- Mixamo (Hips, Spine, Spine1, Spine2, Neck, Head, LeftShoulder, LeftArm, ...),
  with or without a "mixamorig:" style prefix.

Joints not in the map (LHipJoint, lowerneck, Neck1, fingers) are left out;
retargeting folds their rotations into the next mapped descendant.
"""

from __future__ import annotations

from collections.abc import Iterable


def _sided(pairs: dict[str, str]) -> dict[str, str]:
    """Expand {"Left..." source: "left..." target} with the Right counterparts."""
    out = {}
    for src, dst in pairs.items():
        out[src] = dst
        if src.startswith("left"):
            out["right" + src[4:]] = "right" + dst[4:]
    return out


#: Keys are lower-case source names.
CGSPEED: dict[str, str] = {
    "hips": "hips",
    "lowerback": "spine",
    "chest": "chest",
    "chest2": "upperChest",
    "neck": "neck",
    "head": "head",
    **_sided(
        {
            "leftcollar": "leftShoulder",
            "leftshoulder": "leftUpperArm",
            "leftelbow": "leftLowerArm",
            "leftwrist": "leftHand",
            "lefthip": "leftUpperLeg",
            "leftknee": "leftLowerLeg",
            "leftankle": "leftFoot",
            "lefttoe": "leftToes",
        }
    ),
}

_LIMBS = _sided(
    {
        "leftshoulder": "leftShoulder",
        "leftarm": "leftUpperArm",
        "leftforearm": "leftLowerArm",
        "lefthand": "leftHand",
        "leftupleg": "leftUpperLeg",
        "leftleg": "leftLowerLeg",
        "leftfoot": "leftFoot",
        "lefttoebase": "leftToes",
    }
)

CMU_ASF: dict[str, str] = {
    "hips": "hips",
    "lowerback": "spine",
    "spine": "chest",
    "spine1": "upperChest",
    "neck": "neck",
    "head": "head",
    **_LIMBS,
}

MIXAMO: dict[str, str] = {
    "hips": "hips",
    "spine": "spine",
    "spine1": "chest",
    "spine2": "upperChest",
    "neck": "neck",
    "head": "head",
    **_LIMBS,
}


def _key(name: str) -> str:
    """Lower-case name without a namespace prefix ("mixamorig:Hips" -> "hips")."""
    return name.rsplit(":", 1)[-1].lower()


def default_mapping(names: Iterable[str]) -> dict[str, str]:
    """Source joint name -> VRM bone name for the joints of names that a known scheme maps.

    The scheme is chosen from the names: cgspeed if LeftCollar or LeftHip
    appears, CMU ASF-style if LowerBack does, else Mixamo. Matching ignores
    case and a "prefix:" namespace. Names of no scheme are left out.
    """
    names = list(names)
    keys = {_key(n) for n in names}
    if keys & {"leftcollar", "lefthip", "rightcollar", "righthip"}:
        scheme = CGSPEED
    elif "lowerback" in keys:
        scheme = CMU_ASF
    else:
        scheme = MIXAMO
    out: dict[str, str] = {}
    taken: set[str] = set()
    for n in names:
        bone = scheme.get(_key(n))
        if bone is not None and bone not in taken:
            out[n] = bone
            taken.add(bone)
    return out
