"""Three-point VR devices (headset, two controllers): their samples and where they sit on the body.

Device poses are in the avatar's own frame (+X forward, +Y left, +Z up,
metres, quaternions w,x,y,z). The headset pose is the eyes, a site
`head_eye` on the head bone `eye_offset` from the head joint (by default
0.08 m in front of and 0.1 m above it); a controller pose is the grip, a
site `left_palm`/`right_palm` in the middle of the palm. The sites are
world-aligned at the T pose, like the bone frames, so a device orientation
is its bone's world orientation (identity at the T pose).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
import numpy as np
import numpy.typing as npt

from pliant.shared.avatar import AvatarModel
from pliant.shared.errors import MotionError
from pliant.shared.rotations import mat_to_quat

Array = npt.NDArray[np.float64]

SITES = ("head_eye", "left_palm", "right_palm")
DEVICES = ("headset", "left controller", "right controller")


@dataclass(frozen=True)
class ThreePointSample:
    """One reading of the three devices: positions (3,) [m], unit quaternions (4,) (w, x, y, z).

    Quaternions are normalised on construction; a non-finite value or a norm
    off 1 by more than 1 % raises MotionError naming the device.
    """

    head_pos: Array
    head_quat: Array
    left_pos: Array
    left_quat: Array
    right_pos: Array
    right_quat: Array

    def __post_init__(self) -> None:
        for dev, side in zip(DEVICES, ("head", "left", "right"), strict=True):
            for kind, n in (("position", 3), ("quaternion", 4)):
                attr = f"{side}_{'pos' if n == 3 else 'quat'}"
                v = np.asarray(getattr(self, attr), dtype=np.float64)
                if v.shape != (n,):
                    raise MotionError(f"{dev} {kind} must have shape ({n},), got {v.shape}")
                if not np.all(np.isfinite(v)):
                    raise MotionError(f"{dev} {kind} is not finite")
                if n == 4:
                    norm = float(np.linalg.norm(v))
                    if abs(norm - 1.0) > 0.01:
                        raise MotionError(f"{dev} quaternion is not unit length (norm {norm:.4f})")
                    v = v / norm
                object.__setattr__(self, attr, v)

    def site_targets(self) -> list[tuple[Array, Array]]:
        """(position, quaternion) of head_eye, left_palm, right_palm."""
        return [
            (self.head_pos, self.head_quat),
            (self.left_pos, self.left_quat),
            (self.right_pos, self.right_quat),
        ]


def site_model(
    avatar: AvatarModel,
    eye_offset: tuple[float, float, float] = (0.08, 0.0, 0.10),
    palm_fraction: float = 0.35,
) -> mujoco.MjModel:
    """The avatar's model with the three device sites added (world-aligned at the T pose).

    eye_offset: eyes relative to the head joint [m]; palm_fraction: the grip's
    distance from the wrist as a fraction of the hand bone (wrist to finger tips).
    """
    spec = avatar.spec()
    spec.body("head").add_site(name="head_eye", pos=list(eye_offset))
    for side in ("left", "right"):
        tail = np.asarray(avatar.description.skeleton.bone(f"{side}Hand").tail)
        spec.body(f"{side}Hand").add_site(name=f"{side}_palm", pos=list(palm_fraction * tail))
    return spec.compile()


def sites_sample(model: mujoco.MjModel, data: mujoco.MjData, q: Array) -> ThreePointSample:
    """The device sample that the pose q (nv,) produces (forward kinematics of the sites)."""
    data.qpos[:] = q
    mujoco.mj_kinematics(model, data)
    poses: list[Array] = []
    for name in SITES:
        s = model.site(name).id
        poses += [data.site_xpos[s].copy(), mat_to_quat(data.site_xmat[s].reshape(3, 3))]
    return ThreePointSample(*poses)


def standing_qpos(
    avatar: AvatarModel, arm_down_deg: float = 70.0, elbow_deg: float = 30.0
) -> Array:
    """A relaxed standing pose (nv,): legs straight, arms lowered, elbows a little bent forward."""
    q = avatar.rest_qpos()
    names = avatar.joint_names
    for side, sign in (("left", 1.0), ("right", -1.0)):
        q[names.index(f"{side}UpperArm_rx")] = -sign * math.radians(arm_down_deg)
        q[names.index(f"{side}LowerArm_rz")] = -sign * math.radians(elbow_deg)
    return avatar.clamp(q)
