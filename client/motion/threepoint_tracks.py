"""Synthetic three-point tracks (headset and controllers) for tests and demos.

Each track is a joint-space motion of the avatar — the standing pose plus a
few hinges swinging sinusoidally, eased in from the standing pose over the
first `ease` seconds — whose device sites are read off by forward
kinematics, so every sample is reachable and the true pose is known.

- "wave": the right hand waves above the shoulder (forearm up, elbow swinging).
- "reach": both hands forward to a point in front of the chest, the trunk leaning to and fro.
- "nod": the head nods; the arms hang at the sides.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import mujoco
import numpy as np
import numpy.typing as npt

from pliant.client.motion.threepoint_devices import (
    ThreePointSample,
    site_model,
    sites_sample,
    standing_qpos,
)
from pliant.shared.avatar import AvatarModel, build_avatar
from pliant.shared.errors import MotionError

Array = npt.NDArray[np.float64]

#: joint -> (offset from standing [deg], amplitude [deg], frequency [Hz]) per track
TRACKS: dict[str, dict[str, tuple[float, float, float]]] = {
    "wave": {
        "rightUpperArm_rx": (-100.0, 0.0, 0.0),
        "rightUpperArm_ry": (-75.0, 0.0, 0.0),
        "rightLowerArm_rz": (60.0, 25.0, 1.5),
        "head_rz": (-10.0, 0.0, 0.0),
    },
    "reach": {
        "leftUpperArm_rx": (65.0, 0.0, 0.0),
        "leftUpperArm_rz": (-86.0, 0.0, 0.0),
        "leftLowerArm_rz": (-15.0, 0.0, 0.0),
        "rightUpperArm_rx": (-65.0, 0.0, 0.0),
        "rightUpperArm_rz": (86.0, 0.0, 0.0),
        "rightLowerArm_rz": (15.0, 0.0, 0.0),
        "spine_ry": (8.0, 8.0, 0.5),
        "chest_ry": (4.0, 4.0, 0.5),
    },
    "nod": {
        "head_ry": (10.0, 15.0, 1.0),
        "neck_ry": (5.0, 5.0, 1.0),
    },
}


def _smoothstep(u: float) -> float:
    u = min(max(u, 0.0), 1.0)
    return u * u * (3.0 - 2.0 * u)


@dataclass
class ScriptedThreePoint:
    """A synthetic track: call it with t [s] for the ThreePointSample; `qpos_at` gives the truth.

    Attributes:
        kind: "wave", "reach" or "nod".
        avatar: whose body moves (default: the default avatar).
        ease: [s] over which the motion eases in from the standing pose.
        duration: math.inf (the track is periodic).
    """

    kind: str
    avatar: AvatarModel = field(default_factory=build_avatar)
    ease: float = 0.5
    duration: float = math.inf

    def __post_init__(self) -> None:
        if self.kind not in TRACKS:
            raise MotionError(f"unknown three-point track {self.kind!r}; known: {sorted(TRACKS)}")
        names = self.avatar.joint_names
        self._curves = [(names.index(j), *c) for j, c in TRACKS[self.kind].items()]
        self._standing = standing_qpos(self.avatar)
        self._model = site_model(self.avatar)
        self._data = mujoco.MjData(self._model)

    def qpos_at(self, t: float) -> Array:
        """The pose (nv,) that the devices follow at t [s] (inside the joint ranges)."""
        q = self._standing.copy()
        w = _smoothstep(t / self.ease) if self.ease > 0 else 1.0
        for i, offset, amp, freq in self._curves:
            q[i] += w * math.radians(offset + amp * math.sin(2.0 * math.pi * freq * t))
        return self.avatar.clamp(q)

    def __call__(self, t: float) -> ThreePointSample:
        return sites_sample(self._model, self._data, self.qpos_at(t))
