"""Read a VRM file (0.x or 1.0) into Pliant's skeleton, its rest pose and its skinned mesh.

    vrm = read_vrm("Godette.vrm")          # or read_vrm_bytes(data, "Godette.vrm")
    vrm.skeleton                           # bone offsets and tails [m], Pliant's frame

Pliant's skeleton has 22 bones (skeleton.py): the 15 VRM requires plus chest,
upperChest, neck, shoulders and toes where the file has them. It needs chest and neck,
which VRM 1.0 may leave out: a missing one is put between its neighbours and listed in
`synthesized`. The avatar stands with its lowest skinned vertex (without a skin: glTF's
y = 0, as VRM 1.0 says) on the floor and its hips above the origin.
"""

from __future__ import annotations

import hashlib
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from pliant.shared.errors import SkeletonError
from pliant.shared.skeleton import BONE_PARENTS, Bone, Skeleton
from pliant.shared.vrm.errors import VrmError
from pliant.shared.vrm.gltf import load_glb, read_file
from pliant.shared.vrm.humanoid import read_humanoid
from pliant.shared.vrm.mesh import RestMesh, rest_mesh

Array = npt.NDArray[np.float64]

#: Default proportions (skeleton.default_skeleton) used where the file says nothing:
HEAD_JOINT_OF_HEIGHT = 0.9  # the head's joint at 0.9 of the height
HAND_OF_HEIGHT = 0.106  # hand length
FOOT_OF_HEIGHT = 0.081  # heel joint to toe joint, along the floor
TOES_OF_HEIGHT = 0.0375  # toe joint to toe tip


@dataclass(frozen=True)
class VrmAvatar:
    """What a VRM file says about its avatar.

    Attributes:
        source: the file's name.
        version: "0.x" or "1.0".
        sha256: hex digest of the file's bytes (its address on the server).
        skeleton: Pliant's skeleton at rest [m].
        nodes: Pliant bone -> glTF node, for the bones the file has.
        synthesized: Pliant bones the file lacks, placed between their neighbours.
        humanoid: every humanoid bone the file names (fingers, eyes too) -> node.
        mesh: the skinned mesh at rest in the skeleton's frame, None without a skin.
        facing: +1 if the file's avatar faces glTF +Z, -1 if -Z.
    """

    source: str
    version: str
    sha256: str
    skeleton: Skeleton
    nodes: Mapping[str, int]
    synthesized: tuple[str, ...]
    humanoid: Mapping[str, int]
    mesh: RestMesh | None
    facing: int

    @property
    def mapped(self) -> tuple[str, ...]:
        """Pliant bones taken from the file, in skeleton order."""
        return tuple(b for b in self.skeleton.names if b in self.nodes)


def _parent(name: str, present: Mapping[str, object]) -> str | None:
    p = BONE_PARENTS[name]
    while p is not None and p not in present:
        p = BONE_PARENTS[p]
    return p


def _unit(v: Array) -> Array:
    n = float(np.linalg.norm(v))
    return v / n if n > 1e-9 else np.array([0.0, 0.0, 1.0])


def _extent(points: Array, origin: Array, direction: Array) -> float:
    """How far the points reach beyond origin along direction [m] (0 if none)."""
    if len(points) == 0:
        return 0.0
    return float(np.max((points - origin) @ direction))


def _tails(pos: Mapping[str, Array], mesh: RestMesh | None, height: float) -> dict[str, Array]:
    """Each bone's tail: the next joint down the chain, or for leaves the tip [m]."""
    s = height / 1.6
    chain = {
        "hips": "spine",
        "spine": "chest",
        "chest": "upperChest" if "upperChest" in pos else "neck",
        "upperChest": "neck",
        "neck": "head",
    }
    for side in ("left", "right"):
        chain[f"{side}Shoulder"] = f"{side}UpperArm"
        chain[f"{side}UpperArm"] = f"{side}LowerArm"
        chain[f"{side}LowerArm"] = f"{side}Hand"
        chain[f"{side}UpperLeg"] = f"{side}LowerLeg"
        chain[f"{side}LowerLeg"] = f"{side}Foot"
        chain[f"{side}Foot"] = f"{side}Toes"
    tails: dict[str, Array] = {}
    for name, p in pos.items():
        nxt = chain.get(name)
        if nxt is not None and nxt in pos:
            tails[name] = pos[nxt] - p
            continue
        verts = mesh.of(name) if mesh is not None else np.zeros((0, 3))
        if name == "head":
            top = height if len(verts) == 0 else float(verts[:, 2].max())
            tails[name] = np.array([0.0, 0.0, max(top - p[2], 0.05 * s)])
        elif name.endswith("Hand"):
            d = _unit(p - pos[name.replace("Hand", "LowerArm")])
            reach = _extent(verts, p, d)
            length = reach if reach > 0.3 * HAND_OF_HEIGHT * height else HAND_OF_HEIGHT * height
            tails[name] = d * length
        elif name.endswith("Foot"):  # no toes: the toe tip, on the floor
            reach = _extent(verts, p, np.array([1.0, 0.0, 0.0]))
            fwd = reach if reach > 0.02 * s else (FOOT_OF_HEIGHT + TOES_OF_HEIGHT) * height
            tails[name] = np.array([fwd, 0.0, -p[2]])
        elif name.endswith("Toes"):
            reach = _extent(verts, p, np.array([1.0, 0.0, 0.0]))
            fwd = reach if reach > 0.005 * s else TOES_OF_HEIGHT * height
            tails[name] = np.array([fwd, 0.0, 0.0])
        else:  # pragma: no cover - every other bone has its next joint
            raise AssertionError(name)
    return tails


def read_vrm_bytes(data: bytes, source: str) -> VrmAvatar:
    """Read a VRM from its bytes; `source` names it in every error (VrmError)."""
    glb = load_glb(data, source)
    hum = read_humanoid(glb)
    raw: dict[str, Array] = {b: hum.joint(glb, b) for b in BONE_PARENTS if b in hum.nodes}
    synthesized: list[str] = []
    if "chest" not in raw:  # VRM 1.0 may leave chest out: halfway up the spine
        above = raw.get("upperChest", raw.get("neck", raw["head"]))
        raw["chest"] = raw["spine"] + 0.5 * (above - raw["spine"])
        synthesized.append("chest")
    if "neck" not in raw:  # two thirds of the way from the top of the torso to the head
        below = raw.get("upperChest", raw["chest"])
        raw["neck"] = below + (2.0 / 3.0) * (raw["head"] - below)
        synthesized.append("neck")
    order = [b for b in BONE_PARENTS if b in raw]
    nodes = {b: hum.nodes[b] for b in order if b not in synthesized}
    mesh = rest_mesh(glb, hum.to_pliant, {n: b for b, n in nodes.items()}, order)
    floor = float(mesh.vertices[:, 2].min()) if mesh is not None else 0.0
    shift = np.array([raw["hips"][0], raw["hips"][1], floor])
    pos = {b: raw[b] - shift for b in order}
    if mesh is not None:
        mesh = RestMesh(mesh.vertices - shift, mesh.triangles, mesh.bone, mesh.bones)
        height = float(mesh.vertices[:, 2].max())
    else:
        height = float(pos["head"][2]) / HEAD_JOINT_OF_HEIGHT
    if pos["hips"][2] <= 0.0:
        raise VrmError(source, "the hips are not above the floor: not a standing rest pose")
    tails = _tails(pos, mesh, height)
    bones: list[Bone] = []
    for b in order:
        parent = _parent(b, raw)
        off = pos[b] if parent is None else pos[b] - pos[parent]
        bones.append(Bone(b, parent, _tuple3(off), _tuple3(tails[b])))
    try:
        skeleton = Skeleton(tuple(bones), round(height, 6), source)
    except SkeletonError as e:
        raise VrmError(source, f"not a usable skeleton: {e}") from None
    digest = hashlib.sha256(data).hexdigest()
    return VrmAvatar(
        source,
        hum.version,
        digest,
        skeleton,
        nodes,
        tuple(synthesized),
        hum.nodes,
        mesh,
        hum.facing,
    )


def _tuple3(v: Array) -> tuple[float, float, float]:
    return (round(float(v[0]), 6), round(float(v[1]), 6), round(float(v[2]), 6))


def read_vrm(path: str) -> VrmAvatar:
    """Read a VRM file; its size is checked before it is read (VrmError names the file)."""
    data, name = read_file(path)
    return read_vrm_bytes(data, name)
