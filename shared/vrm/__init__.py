"""Avatars people bring: VRM files (0.x and 1.0) read into Pliant's avatar description.

vrm = read_vrm("Godette.vrm")        # skeleton, rest pose, skinned mesh; VrmError if bad
desc = vrm_description(vrm)          # + colliders fitted inside the skin, 50 kg
"""

from pliant.shared.vrm.description import mass_for, vrm_description
from pliant.shared.vrm.errors import VrmError
from pliant.shared.vrm.limits import MAX_VERTICES, MAX_VRM_BYTES
from pliant.shared.vrm.reader import VrmAvatar, read_vrm, read_vrm_bytes

__all__ = [
    "MAX_VERTICES",
    "MAX_VRM_BYTES",
    "VrmAvatar",
    "VrmError",
    "mass_for",
    "read_vrm",
    "read_vrm_bytes",
    "vrm_description",
]
