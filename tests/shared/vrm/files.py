"""Bad VRM files for tests, built with pygltflib from the shared good ones."""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np
import pygltflib


def load(path: Path | str) -> pygltflib.GLTF2:
    return pygltflib.GLTF2.load_from_bytes(Path(path).read_bytes())


def to_bytes(doc: pygltflib.GLTF2) -> bytes:
    out = doc.save_to_bytes()
    return b"".join(out) if isinstance(out, list) else bytes(out)


def without_vrm(path: Path | str) -> bytes:
    doc = load(path)
    doc.extensions = {}
    doc.extensionsUsed = [e for e in doc.extensionsUsed if e not in ("VRM", "VRMC_vrm")]
    return to_bytes(doc)


def without_bone(path: Path | str, bone: str) -> bytes:
    doc = load(path)
    ext = doc.extensions
    if "VRMC_vrm" in ext:
        del ext["VRMC_vrm"]["humanoid"]["humanBones"][bone]
    else:
        hum = ext["VRM"]["humanoid"]
        hum["humanBones"] = [b for b in hum["humanBones"] if b["bone"] != bone]
    return to_bytes(doc)


def with_vertices(path: Path | str, n: int) -> bytes:
    """The file with one more skinned triangle list of n real vertices."""
    doc = load(path)
    blob = doc.binary_blob() or b""
    pad = (-len(blob)) % 4
    blob += b"\0" * pad
    pos = np.zeros((n, 3), dtype=np.float32)
    pos[:, 0] = np.linspace(0.0, 0.1, n, dtype=np.float32)
    view = pygltflib.BufferView(buffer=0, byteOffset=len(blob), byteLength=pos.nbytes)
    doc.bufferViews.append(view)
    doc.accessors.append(
        pygltflib.Accessor(
            bufferView=len(doc.bufferViews) - 1,
            componentType=pygltflib.FLOAT,
            count=n,
            type=pygltflib.VEC3,
            min=[0.0, 0.0, 0.0],
            max=[0.1, 0.0, 0.0],
        )
    )
    prim = pygltflib.Primitive(attributes=pygltflib.Attributes(POSITION=len(doc.accessors) - 1))
    doc.meshes.append(pygltflib.Mesh(primitives=[prim]))
    doc.nodes.append(pygltflib.Node(mesh=len(doc.meshes) - 1))
    doc.scenes[0].nodes.append(len(doc.nodes) - 1)
    blob += pos.tobytes()
    doc.buffers[0].byteLength = len(blob)
    doc.set_binary_blob(blob)
    return to_bytes(doc)


def truncated(path: Path | str, keep: float = 0.6) -> bytes:
    data = Path(path).read_bytes()
    return data[: int(len(data) * keep)]


def truncated_consistent(path: Path | str) -> bytes:
    """Cut short with a header that agrees with the new length (the chunks do not)."""
    data = truncated(path)
    return data[:8] + struct.pack("<I", len(data)) + data[12:]


def without_bone_bytes(data: bytes, bone: str) -> bytes:
    doc = pygltflib.GLTF2.load_from_bytes(data)
    del doc.extensions["VRMC_vrm"]["humanoid"]["humanBones"][bone]
    return to_bytes(doc)
