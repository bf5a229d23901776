"""The skinned mesh at rest, in Pliant's frame, each vertex given to one Pliant bone.

A skinned vertex sits at sum_k w_k (J_k B_k) v (glTF 2.0, 3.7.3: J the joint's world
matrix, B its inverse bind matrix). Each glTF joint counts for the nearest humanoid
bone above it that the skeleton has (fingers for the hand, hair for the head); a
vertex belongs to the bone that carries most of its weight. Meshes without a skin
(props, gizmos) are not part of the body and are left out.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from pliant.shared.vrm.errors import VrmError
from pliant.shared.vrm.gltf import Glb
from pliant.shared.vrm.limits import MAX_TRIANGLES, MAX_VERTICES

Array = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]


@dataclass(frozen=True)
class RestMesh:
    """Triangles of the skinned meshes at rest.

    Attributes:
        vertices: (n, 3) positions in Pliant's frame [m].
        triangles: (m, 3) vertex indices.
        bone: (n,) index into `bones` of the bone each vertex belongs to (-1: none).
        bones: the bone names `bone` indexes.
    """

    vertices: Array
    triangles: IntArray
    bone: IntArray
    bones: tuple[str, ...]

    def of(self, name: str) -> Array:
        """(k, 3) the vertices that belong to bone `name`."""
        if name not in self.bones:
            return np.zeros((0, 3))
        out: Array = self.vertices[self.bone == self.bones.index(name)]
        return out


def _owner(glb: Glb, humanoid_nodes: Mapping[int, str]) -> dict[int, str]:
    """Node -> the nearest humanoid bone at or above it (nodes above the hips: none)."""
    owner: dict[int, str] = {}
    for i in range(len(glb.doc.nodes)):
        j = i
        while j >= 0 and j not in humanoid_nodes:
            j = int(glb.parent[j])
        if j >= 0:
            owner[i] = humanoid_nodes[j]
    return owner


def _counted(glb: Glb) -> tuple[int, int]:
    verts = tris = 0
    for mesh in glb.doc.meshes:
        for prim in mesh.primitives:
            if prim.attributes.POSITION is not None:
                verts += glb.accessor_count(prim.attributes.POSITION)
            if prim.indices is not None:
                tris += glb.accessor_count(prim.indices) // 3
    return verts, tris


def rest_mesh(
    glb: Glb, to_pliant: Array, humanoid_nodes: Mapping[int, str], bones: Sequence[str]
) -> RestMesh | None:
    """The skinned meshes at rest; None if the file has none.

    humanoid_nodes: node index -> Pliant bone name (only bones the skeleton has).
    """
    verts, tris = _counted(glb)
    if verts > MAX_VERTICES:
        raise VrmError(glb.source, f"{verts} vertices; at most {MAX_VERTICES} are accepted")
    if tris > MAX_TRIANGLES:
        raise VrmError(glb.source, f"{tris} triangles; at most {MAX_TRIANGLES} are accepted")
    owner = _owner(glb, humanoid_nodes)
    index = {b: i for i, b in enumerate(bones)}
    all_v: list[Array] = []
    all_t: list[IntArray] = []
    all_b: list[IntArray] = []
    base = 0
    for node_i, node in enumerate(glb.doc.nodes):
        if node.mesh is None or node.skin is None:
            continue
        if not (0 <= node.mesh < len(glb.doc.meshes) and 0 <= node.skin < len(glb.doc.skins)):
            raise VrmError(glb.source, f"node {node_i} names a mesh or skin not in the file")
        skin = glb.doc.skins[node.skin]
        joints = list(skin.joints or ())
        if not joints or any(not 0 <= j < len(glb.doc.nodes) for j in joints):
            raise VrmError(glb.source, f"skin {node.skin} has bad joints")
        if skin.inverseBindMatrices is not None:
            ibm = glb.read(skin.inverseBindMatrices).astype(np.float64)
            if ibm.shape != (len(joints), 16):
                raise VrmError(glb.source, f"skin {node.skin}: inverse bind matrices don't fit")
            ibm_m = ibm.reshape(-1, 4, 4).transpose(0, 2, 1)
        else:
            ibm_m = np.broadcast_to(np.eye(4), (len(joints), 4, 4))
        skin_m = glb.world[joints] @ ibm_m  # (J, 4, 4)
        joint_bone = np.array([index.get(owner.get(j, ""), -1) for j in joints])
        for prim in glb.doc.meshes[node.mesh].primitives:
            a = prim.attributes
            if (prim.mode not in (None, 4)) or a.POSITION is None or a.JOINTS_0 is None:
                continue
            if a.WEIGHTS_0 is None or prim.indices is None:
                continue
            pos = glb.read(a.POSITION).astype(np.float64)
            jnt = glb.read(a.JOINTS_0).astype(np.int64)
            wts = glb.read(a.WEIGHTS_0).astype(np.float64)
            idx = glb.read(prim.indices).astype(np.int64).reshape(-1)
            n = len(pos)
            if pos.shape[1] != 3 or jnt.shape != (n, 4) or wts.shape != (n, 4):
                raise VrmError(glb.source, f"mesh {node.mesh}: skinning attributes don't fit")
            if jnt.size and (jnt.min() < 0 or jnt.max() >= len(joints)):
                raise VrmError(glb.source, f"mesh {node.mesh}: a vertex names a joint not in skin")
            if idx.size % 3 or (idx.size and (idx.min() < 0 or idx.max() >= n)):
                raise VrmError(glb.source, f"mesh {node.mesh}: triangle indices out of range")
            homo = np.concatenate([pos, np.ones((n, 1))], axis=1)
            world = np.zeros((n, 3))
            total = wts.sum(axis=1, keepdims=True)
            w = np.divide(wts, total, out=np.zeros_like(wts), where=total > 0)
            for k in range(4):
                world += w[:, k : k + 1] * np.einsum("nij,nj->ni", skin_m[jnt[:, k]], homo)[:, :3]
            share = np.zeros((n, len(bones)))
            for k in range(4):
                b = joint_bone[jnt[:, k]]
                ok = b >= 0
                np.add.at(share, (np.flatnonzero(ok), b[ok]), w[ok, k])
            dominant = np.where(share.max(axis=1) > 0, share.argmax(axis=1), -1)
            all_v.append(world @ to_pliant.T)
            all_t.append(idx.reshape(-1, 3) + base)
            all_b.append(dominant)
            base += n
    if not all_v:
        return None
    vertices = np.concatenate(all_v)
    if not np.all(np.isfinite(vertices)):
        raise VrmError(glb.source, "a skinned vertex is not finite")
    return RestMesh(vertices, np.concatenate(all_t), np.concatenate(all_b), tuple(bones))
