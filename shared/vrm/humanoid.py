"""VRM humanoid bones -> Pliant's skeleton: which node is which bone, and the rest pose.

VRM 0.x keeps its humanoid under `extensions.VRM.humanoid.humanBones` (a list of
{bone, node}), VRM 1.0 under `extensions.VRMC_vrm.humanoid.humanBones` ({name: {node}}).
Both name bones as Pliant does. The avatar's facing is read from the file (its left
arm's side), not assumed: 1.0 files face +Z, 0.x files mostly -Z.

Pliant's frame: +X forward, +Y left, +Z up, in metres (skeleton.py).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from pliant.shared.skeleton import BONE_PARENTS
from pliant.shared.vrm.errors import VrmError
from pliant.shared.vrm.gltf import Glb

Array = npt.NDArray[np.float64]

#: The bones VRM 1.0 requires (VRM 0.x also requires chest and neck).
VRM_REQUIRED: tuple[str, ...] = (
    "hips",
    "spine",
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
)
#: Pliant's optional bones, used where the file has them.
VRM_OPTIONAL: tuple[str, ...] = tuple(b for b in BONE_PARENTS if b not in VRM_REQUIRED)


@dataclass(frozen=True)
class Humanoid:
    """The humanoid of a VRM file.

    Attributes:
        version: "0.x" or "1.0".
        nodes: every humanoid bone the file names (fingers and eyes too) -> node index.
        to_pliant: (3, 3) rotation from glTF world coordinates to Pliant's frame.
        facing: +1 if the avatar faces glTF +Z, -1 if -Z.
    """

    version: str
    nodes: Mapping[str, int]
    to_pliant: Array
    facing: int

    def joint(self, glb: Glb, bone: str) -> Array:
        """(3,) a bone's joint position at rest in Pliant's frame [m] (floor not yet applied)."""
        out: Array = self.to_pliant @ glb.world[self.nodes[bone]][:3, 3]
        return out


def _bones_0x(source: str, vrm: Any) -> dict[str, int]:
    try:
        items = vrm["humanoid"]["humanBones"]
        return {str(b["bone"]): int(b["node"]) for b in items}
    except (KeyError, TypeError, ValueError):
        raise VrmError(source, "extensions.VRM.humanoid.humanBones is malformed") from None


def _bones_1x(source: str, vrm: Any) -> dict[str, int]:
    try:
        items = vrm["humanoid"]["humanBones"]
        return {str(k): int(v["node"]) for k, v in items.items()}
    except (KeyError, TypeError, ValueError, AttributeError):
        raise VrmError(source, "extensions.VRMC_vrm.humanoid.humanBones is malformed") from None


def read_humanoid(glb: Glb) -> Humanoid:
    """The humanoid bones of a loaded GLB; VrmError if it is not a usable VRM."""
    ext = glb.extensions
    if "VRMC_vrm" in ext:
        version, nodes = "1.0", _bones_1x(glb.source, ext["VRMC_vrm"])
    elif "VRM" in ext:
        version, nodes = "0.x", _bones_0x(glb.source, ext["VRM"])
    else:
        raise VrmError(glb.source, "a glTF file without a VRM extension (neither VRMC_vrm nor VRM)")
    missing = [b for b in VRM_REQUIRED if b not in nodes]
    if missing:
        raise VrmError(glb.source, f"the humanoid lacks required bones: {', '.join(missing)}")
    n = len(glb.doc.nodes)
    for bone, node in nodes.items():
        if not 0 <= node < n:
            raise VrmError(glb.source, f"humanoid bone {bone!r} names node {node}, not in file")
    if len(set(nodes.values())) != len(nodes):
        raise VrmError(glb.source, "two humanoid bones name the same node")
    left = glb.world[nodes["leftUpperArm"]][:3, 3]
    right = glb.world[nodes["rightUpperArm"]][:3, 3]
    if abs(left[0] - right[0]) < 1e-4:
        raise VrmError(glb.source, "the arms are not apart along X: not a T pose facing Z")
    facing = 1 if left[0] > right[0] else -1  # left = up x forward
    # rows: Pliant's x (forward), y (left), z (up), in glTF coordinates
    to_pliant = np.array([[0.0, 0.0, facing], [facing, 0.0, 0.0], [0.0, 1.0, 0.0]])
    return Humanoid(version, nodes, to_pliant, facing)
