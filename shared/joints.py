"""Joint layout of the avatar: which hinges each bone has, in which order, and their ranges.

Every joint is a scalar hinge (or, at the root, a slide): MuJoCo's position
actuators are implicit in position under the `discrete` integrator only on
scalar joints, and the tracking simulation's x1000 gains need that.

A bone with several hinges composes them intrinsically in the listed order,
as MuJoCo does for several joints in one body: R = R(a1, q1) R(a2, q2) ...
The order puts the axis that rarely turns far in the middle, away from the
Euler singularity (the twist of a limb, the pitch of spine and head).

Axes are in the bone's rest frame (world-aligned at T pose: +X forward,
+Y left, +Z up). Ranges are for the left side in degrees; the right side
mirrors them through the XZ plane (rotations about X and Z change sign).
Ranges follow the usual clinical ranges of motion (AAOS, Greene & Heckman
1994), trimmed where the primitive colliders would interpenetrate.
"""

from __future__ import annotations

from dataclasses import dataclass

AXES: dict[str, tuple[float, float, float]] = {
    "x": (1.0, 0.0, 0.0),
    "y": (0.0, 1.0, 0.0),
    "z": (0.0, 0.0, 1.0),
}


@dataclass(frozen=True)
class Hinge:
    """One rotational degree of freedom of a bone.

    Attributes:
        axis: "x", "y" or "z", in the bone's rest frame.
        range_deg: (lower, upper) [deg].
    """

    axis: str
    range_deg: tuple[float, float]


# Left side and centre line; right side derived by mirroring.
_LAYOUT: dict[str, tuple[Hinge, ...]] = {
    # z: twist, y: forward bend (+), x: side bend
    "spine": (Hinge("z", (-30, 30)), Hinge("y", (-25, 40)), Hinge("x", (-25, 25))),
    "chest": (Hinge("z", (-30, 30)), Hinge("y", (-25, 40)), Hinge("x", (-25, 25))),
    "upperChest": (Hinge("z", (-20, 20)), Hinge("y", (-20, 30)), Hinge("x", (-20, 20))),
    "neck": (Hinge("z", (-45, 45)), Hinge("y", (-40, 50)), Hinge("x", (-30, 30))),
    "head": (Hinge("z", (-45, 45)), Hinge("y", (-40, 40)), Hinge("x", (-30, 30))),
    # clavicle: z protraction, x elevation (+ up on the left)
    "leftShoulder": (Hinge("z", (-20, 20)), Hinge("x", (-10, 30))),
    # x raises (+) / lowers (-) the left arm, y twists, z swings it forward (-)
    "leftUpperArm": (Hinge("x", (-100, 110)), Hinge("y", (-90, 90)), Hinge("z", (-135, 60))),
    # z flexes the left elbow forward (-), y twists the forearm
    "leftLowerArm": (Hinge("z", (-150, 0)), Hinge("y", (-90, 90))),
    "leftHand": (Hinge("x", (-70, 70)), Hinge("z", (-30, 30))),
    # y flexes the hip forward (-), x abducts the left leg (+), z twists
    "leftUpperLeg": (Hinge("y", (-120, 30)), Hinge("x", (-30, 50)), Hinge("z", (-45, 45))),
    "leftLowerLeg": (Hinge("y", (0, 150)),),
    # y: plantar flexion (+) / dorsiflexion (-), x: inversion
    "leftFoot": (Hinge("y", (-30, 50)), Hinge("x", (-25, 25))),
    "leftToes": (Hinge("y", (-50, 30)),),
}


def _mirror(h: Hinge) -> Hinge:
    if h.axis == "y":
        return h
    lo, hi = h.range_deg
    return Hinge(h.axis, (-hi, -lo))


def _full_layout() -> dict[str, tuple[Hinge, ...]]:
    out = dict(_LAYOUT)
    for name, hinges in _LAYOUT.items():
        if name.startswith("left"):
            out["right" + name[4:]] = tuple(_mirror(h) for h in hinges)
    return out


JOINT_LAYOUT: dict[str, tuple[Hinge, ...]] = _full_layout()

#: Root degrees of freedom: three slides, then yaw, pitch, roll hinges.
ROOT_SLIDES: tuple[str, ...] = ("x", "y", "z")
ROOT_HINGES: tuple[str, ...] = ("z", "y", "x")
ROOT_DOFS = len(ROOT_SLIDES) + len(ROOT_HINGES)


def hinges_of(bone: str) -> tuple[Hinge, ...]:
    """The hinges of a non-root bone, in composition order."""
    return JOINT_LAYOUT[bone]


def joint_name(bone: str, axis: str) -> str:
    """The MuJoCo joint name of a bone's hinge (root: `hips_tx` ... `hips_rx`)."""
    return f"{bone}_r{axis}"
