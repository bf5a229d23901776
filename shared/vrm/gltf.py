"""A glTF binary (GLB) file as arrays: accessors decoded, node transforms composed.

Parsing is pygltflib's; this module adds the checks a file from a stranger needs
(sizes first, every accessor inside its buffer) and the numpy views the reader uses.
Lengths are in the file's units (metres for VRM), in glTF's frame (+Y up).
"""

from __future__ import annotations

import logging
import warnings
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt
import pygltflib

from pliant.shared.vrm.errors import VrmError
from pliant.shared.vrm.limits import MAX_NODES, MAX_VRM_BYTES

Array = npt.NDArray[np.float64]

_COMPONENTS: dict[int, type[np.generic]] = {
    5120: np.int8,
    5121: np.uint8,
    5122: np.int16,
    5123: np.uint16,
    5125: np.uint32,
    5126: np.float32,
}
_WIDTH = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT2": 4, "MAT3": 9, "MAT4": 16}
_GLB_MAGIC = b"glTF"


@dataclass(frozen=True)
class Glb:
    """A loaded GLB: the parsed document, its binary chunk, each node's parent and world matrix.

    Attributes:
        source: the file's name, for messages.
        doc: pygltflib's document.
        blob: the binary chunk.
        parent: (nodes,) parent node index, -1 for roots.
        world: (nodes, 4, 4) node-to-world matrices at rest (column vectors).
    """

    source: str
    doc: pygltflib.GLTF2
    blob: bytes
    parent: npt.NDArray[np.int64]
    world: Array

    @property
    def extensions(self) -> dict[str, Any]:
        ext = self.doc.extensions
        return ext if isinstance(ext, dict) else {}

    def accessor_count(self, index: int) -> int:
        """How many elements an accessor holds (read from the JSON; nothing decoded)."""
        return int(self._accessor(index).count)

    def _accessor(self, index: int) -> Any:
        if not 0 <= index < len(self.doc.accessors):
            raise VrmError(self.source, f"accessor {index} does not exist")
        return self.doc.accessors[index]

    def read(self, index: int) -> npt.NDArray[Any]:
        """Accessor `index` as a (count, width) array (normalized integers as float in [0, 1])."""
        acc = self._accessor(index)
        what = f"accessor {index}"
        if acc.sparse is not None:
            raise VrmError(self.source, f"{what} is sparse, which avatars may not use here")
        dtype = _COMPONENTS.get(acc.componentType)
        width = _WIDTH.get(acc.type)
        if dtype is None or width is None or acc.bufferView is None:
            raise VrmError(self.source, f"{what} has an unknown type or no buffer view")
        if not 0 <= acc.bufferView < len(self.doc.bufferViews):
            raise VrmError(self.source, f"{what} names buffer view {acc.bufferView}, not in file")
        view = self.doc.bufferViews[acc.bufferView]
        item = np.dtype(dtype).itemsize * width
        stride = view.byteStride or item
        start = (view.byteOffset or 0) + (acc.byteOffset or 0)
        count = int(acc.count)
        end = start + (stride * (count - 1) + item if count else 0)
        view_end = (view.byteOffset or 0) + view.byteLength
        if view.buffer != 0 or end > view_end or view_end > len(self.blob) or stride < item:
            raise VrmError(self.source, f"{what} reaches past the end of the binary chunk")
        raw = np.frombuffer(self.blob, dtype=np.uint8, count=end - start, offset=start)
        if stride == item:
            out = raw[: count * item].view(dtype).reshape(count, width)
        else:
            rows = np.lib.stride_tricks.as_strided(raw, (count, item), (stride, 1))
            out = np.ascontiguousarray(rows).view(dtype).reshape(count, width)
        if acc.normalized and dtype is not np.float32:
            top = float(np.iinfo(dtype).max)  # type: ignore[type-var]
            scaled: npt.NDArray[Any] = out.astype(np.float64) / top
            return scaled
        result: npt.NDArray[Any] = out
        return result


def _local_matrix(node: Any) -> Array:
    if node.matrix is not None:
        m = np.asarray(node.matrix, dtype=np.float64)
        if m.shape != (16,):
            raise ValueError("matrix needs 16 numbers")
        return m.reshape(4, 4).T  # glTF stores column-major
    t = np.asarray(node.translation if node.translation is not None else (0, 0, 0), float)
    x, y, z, w = node.rotation if node.rotation is not None else (0, 0, 0, 1)
    s = np.asarray(node.scale if node.scale is not None else (1, 1, 1), float)
    n = np.sqrt(x * x + y * y + z * z + w * w)
    if not n > 0:
        raise ValueError("rotation is not a unit quaternion")
    x, y, z, w = x / n, y / n, z / n, w / n
    r = np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )
    m = np.eye(4)
    m[:3, :3] = r * s
    m[:3, 3] = t
    return m


def _transforms(source: str, doc: pygltflib.GLTF2) -> tuple[npt.NDArray[np.int64], Array]:
    n = len(doc.nodes)
    if n > MAX_NODES:
        raise VrmError(source, f"{n} nodes; at most {MAX_NODES} are accepted")
    parent = np.full(n, -1, dtype=np.int64)
    for i, node in enumerate(doc.nodes):
        for c in node.children or ():
            if not 0 <= c < n or parent[c] != -1 or c == i:
                raise VrmError(source, f"node {i} has a bad child {c} (the nodes are not a tree)")
            parent[c] = i
    world = np.zeros((n, 4, 4))
    done = np.zeros(n, dtype=bool)
    order: list[int] = []
    for root in np.flatnonzero(parent == -1):
        stack = [int(root)]
        while stack:
            i = stack.pop()
            order.append(i)
            stack.extend(doc.nodes[i].children or ())
    if len(order) != n:
        raise VrmError(source, "the nodes have a cycle")
    for i in order:
        try:
            local = _local_matrix(doc.nodes[i])
        except (TypeError, ValueError) as e:
            raise VrmError(source, f"node {i} has a bad transform: {e}") from None
        world[i] = local if parent[i] < 0 else world[parent[i]] @ local
        done[i] = True
    if not np.all(np.isfinite(world)):
        raise VrmError(source, "a node's transform is not finite")
    return parent, world


def load_glb(data: bytes, source: str) -> Glb:
    """Parse GLB bytes; raise VrmError naming `source` and the fault."""
    if len(data) > MAX_VRM_BYTES:
        raise VrmError(source, f"{len(data)} bytes; at most {MAX_VRM_BYTES} are accepted")
    if data[:4] != _GLB_MAGIC:
        raise VrmError(source, "not a glTF binary (GLB) file: it does not start with 'glTF'")
    if len(data) < 20:
        raise VrmError(source, f"truncated: {len(data)} bytes, shorter than a GLB header")
    declared = int.from_bytes(data[8:12], "little")
    if declared != len(data):
        raise VrmError(
            source,
            f"truncated or padded: the header says {declared} bytes, the file has {len(data)}",
        )
    quiet = logging.getLogger("pygltflib")
    level = quiet.level
    quiet.setLevel(logging.CRITICAL)  # its own complaints come back to us as exceptions
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            doc = pygltflib.GLTF2.load_from_bytes(data)
            blob = doc.binary_blob() or b""
    except Exception as e:  # pygltflib raises whatever its parser meets
        raise VrmError(source, f"not a readable GLB: {type(e).__name__}: {e}") from None
    finally:
        quiet.setLevel(level)
    if doc is None or not isinstance(doc, pygltflib.GLTF2):
        raise VrmError(source, "not a readable GLB")
    parent, world = _transforms(source, doc)
    return Glb(source, doc, bytes(blob), parent, world)


def read_file(path: str) -> tuple[bytes, str]:
    """A file's bytes, its size checked before it is read."""
    import os

    name = os.path.basename(path)
    try:
        size = os.stat(path).st_size
        if size > MAX_VRM_BYTES:
            raise VrmError(name, f"{size} bytes; at most {MAX_VRM_BYTES} (32 MiB) are accepted")
        with open(path, "rb") as f:
            data = f.read(MAX_VRM_BYTES + 1)
    except OSError as e:
        raise VrmError(name, f"cannot be read: {e.strerror}") from None
    if len(data) > MAX_VRM_BYTES:
        raise VrmError(name, f"more than {MAX_VRM_BYTES} bytes; that many are accepted")
    return data, name
