"""What a VRM file may hold: refused above these, before anything big is decoded."""

from __future__ import annotations

#: Largest VRM file accepted [bytes]: 32 MiB (a VRoid avatar is 10 to 25 MB).
MAX_VRM_BYTES = 32 * 1024 * 1024
#: Most vertices over all meshes (a detailed VRoid avatar has about 100 000).
MAX_VERTICES = 500_000
#: Most triangles over all meshes.
MAX_TRIANGLES = 1_000_000
#: Most glTF nodes.
MAX_NODES = 4096
