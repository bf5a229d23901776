"""The paper's contact situations (sections 6.2, 6.3 and 7), as scripted scenes.

The acting avatar (player 1) stands at the origin facing +X and performs a
keyframed motion; the other avatar (player 2) holds a relaxed stance. Where
the other avatar or a prop sits is computed from forward kinematics of the
*input* motion, so that the input drives the acting body a known depth into
its target: the input goes through; physics decides what really happens.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import mujoco
import numpy as np
import numpy.typing as npt

from pliant.client.motion.pose import MotionSource
from pliant.client.motion.qpos_pose import pose_to_qpos
from pliant.client.motion.scripted import Keyframe, KeyframeMotion
from pliant.shared.avatar import AvatarModel
from pliant.shared.room.model import Placement
from pliant.shared.room.scene import Prop, Scene

Array = npt.NDArray[np.float64]

#: A relaxed standing pose: arms down by the sides, elbows a little bent.
STANCE: dict[str, list[float]] = {
    "leftUpperArm": [-75, 0, 0],
    "rightUpperArm": [75, 0, 0],
    "leftLowerArm": [-15, 0],
    "rightLowerArm": [15, 0],
}


def with_bones(base: dict[str, list[float]], **bones: list[float]) -> dict[str, list[float]]:
    """A keyframe's bone angles: `base` with some bones set otherwise."""
    out = dict(base)
    out.update(bones)
    return out


@dataclass(frozen=True)
class Situation:
    """One scene: who does what, where the target is, what to measure.

    Attributes:
        name: the paper's label.
        motion: the acting avatar's input motion.
        other: placement of the other avatar; yaw pi faces the actor.
        other_motion: its input (a stance).
        props: the scene's props.
        target: "avatar" (contact with the other avatar counts) or prop names.
        seconds: how long to simulate.
        frames: times [s] of the pictures.
    """

    name: str
    motion: MotionSource
    other: Placement
    other_motion: MotionSource
    props: tuple[Prop, ...] = ()
    target: tuple[str, ...] = ("avatar",)
    seconds: float = 4.0
    frames: tuple[float, ...] = (0.5, 1.0, 1.5, 2.5)
    camera: tuple[float, float, float, float] = (0.4, 0.0, 1.1, 2.6)  # lookat x, y, z, distance
    view: tuple[float, float] = (90.0, -10.0)  # azimuth, elevation [deg]: from the actor's right
    description: str = ""
    extra: dict[str, float] = field(default_factory=dict)

    def scene(self) -> Scene:
        return Scene(self.name, self.props)


def _geom_center(avatar: AvatarModel, motion: MotionSource, t: float, body: str) -> Array:
    m = mujoco.MjModel.from_xml_string(avatar.mjcf)
    d = mujoco.MjData(m)
    d.qpos[:] = pose_to_qpos(avatar, motion.pose_at(t))
    mujoco.mj_kinematics(m, d)
    out: Array = d.geom_xpos[m.geom(f"{body}_geom").id].copy()
    return out


def _motion(
    frames: list[tuple[float, dict[str, list[float]]]], avatar: AvatarModel, name: str
) -> KeyframeMotion:
    return KeyframeMotion(
        tuple(Keyframe(t, a) for t, a in frames), avatar.description.skeleton, name=name
    )


def _stance(avatar: AvatarModel) -> KeyframeMotion:
    return _motion([(0.0, STANCE)], avatar, "stance")


def hit(avatar: AvatarModel) -> Situation:
    chamber = with_bones(STANCE, rightUpperArm=[0, -10, 50], rightLowerArm=[110, 0])
    peak = with_bones(STANCE, rightUpperArm=[0, -18, 90], rightLowerArm=[0, 0])
    motion = _motion(
        [
            (0.0, STANCE),
            (0.5, chamber),
            (0.75, chamber),
            (0.95, peak),
            (1.3, peak),
            (1.8, chamber),
            (2.3, STANCE),
            (4.0, STANCE),
        ],
        avatar,
        "hit",
    )
    fist = _geom_center(avatar, motion, 0.95, "rightHand")
    # The other's head (sphere r 0.09, 0.01 m in front of its neck axis) so the fist goes 8 cm in.
    s = avatar.description.skeleton.height / 1.6
    head_x = fist[0] + 0.085 * s + 0.09 * s - 0.08
    head_z_rest = 1.515 * s
    return Situation(
        "hit",
        motion,
        Placement(head_x + 0.01 * s, float(fist[1]), math.pi),
        _stance(avatar),
        frames=(0.7, 0.95, 1.15, 2.5),
        camera=(0.45, 0.0, 1.3, 2.2),
        description="punch the other avatar's face",
        extra={"input_depth_m": 0.08, "head_z": head_z_rest},
    )


def slap(avatar: AvatarModel) -> Situation:
    back = with_bones(STANCE, rightUpperArm=[10, 0, -30], rightLowerArm=[10, 0])
    # The swing ends with the hand 8 cm into the other's back, as the hit's fist ends 8 cm
    # into the face: a performer who feels nothing goes a little past the surface. It
    # used to swing on through the other's torso to the arm straight ahead (90 deg, the
    # back at 30 deg): a method that does not pass through was then measured by how far
    # the input's hand travelled beyond the back (`pliant bench contact`'s deflection:
    # PD-STRONG 473 mm, pressed on the back for 0.88 s), not by how the arm gives.
    strike = with_bones(STANCE, rightUpperArm=[10, 0, 37.5], rightLowerArm=[10, 0])
    motion = _motion(
        [
            (0.0, STANCE),
            (0.5, back),
            (0.8, back),
            (1.0, strike),
            (1.4, strike),
            (2.2, STANCE),
            (4.0, STANCE),
        ],
        avatar,
        "slap",
    )
    meets = with_bones(STANCE, rightUpperArm=[10, 0, 30], rightLowerArm=[10, 0])
    hand = _geom_center(avatar, _motion([(0.0, meets)], avatar, "slap"), 0.0, "rightHand")
    s = avatar.description.skeleton.height / 1.6
    # The other stands with its back (upper chest, r 0.10) where the hand meets it.
    other = Placement(float(hand[0]) + 0.10 * s + 0.02, float(hand[1]) + 0.12 * s, 0.0)
    return Situation(
        "slap",
        motion,
        other,
        _stance(avatar),
        frames=(0.8, 0.95, 1.2, 2.5),
        camera=(0.5, -0.3, 1.2, 2.4),
        description="slap the other avatar on the back",
        extra={"input_depth_m": 0.08},
    )


def stroke(avatar: AvatarModel) -> Situation:
    def up(e: float) -> dict[str, list[float]]:
        return with_bones(STANCE, rightUpperArm=[0, -e, 90], rightLowerArm=[0, 0], rightHand=[0, 0])

    frames: list[tuple[float, dict[str, list[float]]]] = [(0.0, STANCE), (0.6, up(45))]
    t = 0.6
    for _ in range(3):
        frames += [(t + 0.4, up(27)), (t + 0.8, up(35))]
        t += 0.8
    frames += [(t + 0.4, up(45)), (t + 1.0, STANCE), (t + 2.5, STANCE)]
    motion = _motion(frames, avatar, "stroke")
    low = _geom_center(avatar, motion, 1.0, "rightHand")
    s = avatar.description.skeleton.height / 1.6
    # The other's head top (1.605 s) 3 cm above the lowest palm: the input strokes through the hair.
    other = Placement(float(low[0]) + 0.01 * s - 0.02, float(low[1]), math.pi)
    shift = (low[2] - 0.016 * s) - (1.605 * s - 0.03)
    return Situation(
        "stroke",
        motion,
        other,
        _stance(avatar),
        seconds=t + 2.5,
        frames=(1.0, 1.4, 1.8, t + 2.0),
        camera=(0.4, 0.0, 1.35, 2.2),
        description="stroke the other avatar's head",
        extra={"palm_below_head_top_m": float(0.03 + shift)},
    )


def hug(avatar: AvatarModel) -> Situation:
    wrap = with_bones(
        STANCE,
        leftUpperArm=[0, 0, -70],
        rightUpperArm=[0, 0, 70],
        leftLowerArm=[-95, 0],
        rightLowerArm=[95, 0],
    )
    open_ = with_bones(
        STANCE,
        leftUpperArm=[0, 0, -45],
        rightUpperArm=[0, 0, 45],
        leftLowerArm=[-20, 0],
        rightLowerArm=[20, 0],
    )
    motion = _motion(
        [
            (0.0, STANCE),
            (0.6, open_),
            (1.2, wrap),
            (2.2, wrap),
            (2.8, open_),
            (3.3, STANCE),
            (4.8, STANCE),
        ],
        avatar,
        "hug",
    )
    s = avatar.description.skeleton.height / 1.6
    return Situation(
        "hug",
        motion,
        Placement(0.38 * s, 0.0, math.pi),
        _stance(avatar),
        seconds=4.8,
        frames=(0.8, 1.3, 2.0, 4.0),
        camera=(0.2, 0.0, 1.15, 2.0),
        view=(135.0, -40.0),
        description="hug the other avatar",
    )


def _sweep(avatar: AvatarModel, name: str) -> KeyframeMotion:
    side = with_bones(STANCE, rightUpperArm=[20, 0, -10], rightLowerArm=[0, 0])
    front = with_bones(STANCE, rightUpperArm=[20, 0, 110], rightLowerArm=[0, 0])
    # ends holding the arm forward: lowering it would land on the table
    return _motion(
        [(0.0, STANCE), (0.5, side), (0.8, side), (1.25, front), (4.0, front)], avatar, name
    )


def _bottles(avatar: AvatarModel, motion: KeyframeMotion, t: float, count: int) -> tuple[Prop, ...]:
    c = _geom_center(avatar, motion, t, "rightHand")
    r, half_h = 0.045, 0.15
    top = float(c[2]) - half_h  # the hand passes through the bottles' middle
    props = [
        Prop(
            "table",
            "box",
            (0.25, 0.3, top / 2),
            (float(c[0]) + 0.1, float(c[1]), top / 2),
            free=False,
            rgba=(0.55, 0.4, 0.3, 1.0),
        )
    ]
    # a 3 x 2 block ahead of the hand, in the direction it sweeps (+x, +y)
    spots = [(0.0, 0.0), (0.1, 0.0), (0.2, 0.0), (0.0, 0.1), (0.1, 0.1), (0.2, 0.1)][:count]
    for i, (dx, dy) in enumerate(spots):
        props.append(
            Prop(
                f"bottle{i}",
                "cylinder",
                (r, half_h),
                mass=1.5,
                pos=(float(c[0]) + dx, float(c[1]) + dy, top + half_h + 0.001),
                rgba=(0.2, 0.6, 0.3, 0.9),
            )
        )
    return tuple(props)


def bottles_9kg(avatar: AvatarModel) -> Situation:
    motion = _sweep(avatar, "9kg")
    props = _bottles(avatar, motion, 1.0, 6)
    names = tuple(p.name for p in props if p.free)
    return Situation(
        "9kg",
        motion,
        Placement(-0.6, 1.2, -math.pi / 2),
        _stance(avatar),
        props,
        names,
        frames=(0.9, 1.0, 1.15, 2.0),
        camera=(0.4, -0.3, 1.0, 2.6),
        description="hit a bunch of bottles weighing 9 kg",
    )


def bottle_1_5kg(avatar: AvatarModel) -> Situation:
    motion = _sweep(avatar, "1.5kg")
    props = _bottles(avatar, motion, 1.0, 1)
    return Situation(
        "1.5kg",
        motion,
        Placement(-0.6, 1.2, -math.pi / 2),
        _stance(avatar),
        props,
        ("bottle0",),
        frames=(0.9, 1.0, 1.15, 2.0),
        camera=(0.4, -0.3, 1.0, 2.6),
        description="hit one 1.5 kg bottle",
    )


def bump(avatar: AvatarModel) -> Situation:
    hold = with_bones(STANCE, rightUpperArm=[0, 0, 90], rightLowerArm=[0, 0])
    motion = _motion([(0.0, STANCE), (0.5, hold), (4.0, hold)], avatar, "bump")
    target = _geom_center(avatar, motion, 1.0, "rightLowerArm")
    flight, g, speed = 0.2, 9.81, 4.0
    # thrown from the side so that it reaches the forearm after `flight` seconds (the
    # upward velocity cancels the drop); contact.py holds it still until launch_t
    start = (float(target[0]), float(target[1]) - speed * flight, float(target[2]))
    cube = Prop(
        "cube",
        "box",
        (0.08, 0.08, 0.08),
        pos=start,
        mass=2.0,
        vel=(0.0, speed, 0.5 * g * flight),
        rgba=(0.9, 0.7, 0.2, 1.0),
    )
    return Situation(
        "bump",
        motion,
        Placement(-0.6, 1.2, -math.pi / 2),
        _stance(avatar),
        (cube,),
        ("cube",),
        frames=(1.0, 1.2, 1.4, 2.5),
        camera=(0.4, -0.3, 1.2, 2.4),
        description="a cube thrown at the avatar's arm",
        extra={"launch_t": 1.0, "flight_s": flight},
    )


def wall(avatar: AvatarModel) -> Situation:
    push = with_bones(
        STANCE,
        leftUpperArm=[0, 0, -90],
        rightUpperArm=[0, 0, 90],
        leftLowerArm=[0, 0],
        rightLowerArm=[0, 0],
        leftHand=[0, 0],
        rightHand=[0, 0],
    )
    motion = _motion(
        [(0.0, STANCE), (0.6, STANCE), (1.3, push), (2.3, push), (2.9, STANCE), (4.5, STANCE)],
        avatar,
        "wall",
    )
    hand = _geom_center(avatar, motion, 1.3, "rightHand")
    s = avatar.description.skeleton.height / 1.6
    face = float(hand[0]) + 0.085 * s - 0.10  # the input pushes the finger tips 10 cm into the wall
    w = Prop(
        "wall",
        "box",
        (0.05, 1.0, 1.2),
        (face + 0.05, 0.0, 1.2),
        free=False,
        rgba=(0.7, 0.7, 0.75, 1.0),
    )
    return Situation(
        "wall",
        motion,
        Placement(-0.6, 1.4, -math.pi / 2),
        _stance(avatar),
        (w,),
        ("wall",),
        seconds=4.5,
        frames=(1.0, 1.6, 2.2, 3.5),
        camera=(0.3, -0.5, 1.1, 2.6),
        description="push against a fixed wall (section 7)",
    )


SITUATIONS: dict[str, Callable[[AvatarModel], Situation]] = {
    "9kg": bottles_9kg,
    "1.5kg": bottle_1_5kg,
    "hit": hit,
    "slap": slap,
    "stroke": stroke,
    "hug": hug,
    "bump": bump,
    "wall": wall,
}
