"""The paper's scenes as roles for simulated players, and where the room puts them.

A scenario gives each role (actor, other) a motion in its own play space and
the room's spawn points, taken from the paper's situations
(client/situations.py, which the contact benchmark plays offline), so that
bots over the network perform exactly what the offline benchmark measures.
`paper-loop` strings hit, slap, stroke and hug together in a loop: the other
player stays on its spawn and turns where a scene needs it; the actor walks
(slides) to the right spot for each.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from pliant.client.motion.pose import MotionSource
from pliant.client.motion.scripted import Keyframe, KeyframeMotion, ShoulderSweep
from pliant.client.situations import SITUATIONS, STANCE, Situation
from pliant.shared.avatar import AvatarModel
from pliant.shared.errors import ConfigError
from pliant.shared.room.model import Placement

LOOP_SCENES = ("hit", "slap", "stroke", "hug")
OTHER_SPAWN = Placement(1.0, 0.0, math.pi)  # the other player in paper-loop
TRANSITION_S = 1.0


@dataclass(frozen=True)
class Scenario:
    name: str
    actor: MotionSource
    other: MotionSource
    spawns: tuple[Placement, Placement]


def _shifted(sit: Situation, offset: tuple[float, float], t0: float) -> list[Keyframe]:
    motion = sit.motion
    assert isinstance(motion, KeyframeMotion)
    return [Keyframe(t0 + k.t, k.angles, (offset[0], offset[1], 0.0)) for k in motion.keyframes]


def paper_loop(avatar: AvatarModel) -> Scenario:
    """hit, slap, stroke, hug, one after the other, forever."""
    first = SITUATIONS[LOOP_SCENES[0]](avatar).other
    home = (OTHER_SPAWN.x - first.x, OTHER_SPAWN.y - first.y, 0.0)
    actor: list[Keyframe] = [Keyframe(0.0, STANCE, home)]
    other: list[Keyframe] = [Keyframe(0.0, STANCE)]
    t = 0.0
    for name in LOOP_SCENES:
        sit = SITUATIONS[name](avatar)
        p = sit.other
        # The other stays at its spawn and turns to the scene's yaw; the actor stands
        # where the scene puts it relative to the other.
        turn = math.degrees(p.yaw - OTHER_SPAWN.yaw)
        turn = (turn + 180.0) % 360.0 - 180.0
        offset = (OTHER_SPAWN.x - p.x, OTHER_SPAWN.y - p.y)
        start = t + TRANSITION_S
        actor.append(Keyframe(start, STANCE, (offset[0], offset[1], 0.0)))
        actor += _shifted(sit, offset, start)[1:]
        end = start + sit.motion.duration
        other.append(Keyframe(t + 0.5, {**STANCE, "hips": [turn, 0, 0]}))
        other.append(Keyframe(end, {**STANCE, "hips": [turn, 0, 0]}))
        t = end
    # back to the start, so that the loop closes without a jump
    actor.append(Keyframe(t + TRANSITION_S, STANCE, home))
    other.append(Keyframe(t + TRANSITION_S, STANCE))
    skel = avatar.description.skeleton
    return Scenario(
        "paper-loop",
        KeyframeMotion(tuple(actor), skel, loop=True, name="paper-loop actor"),
        KeyframeMotion(tuple(other), skel, loop=True, name="paper-loop other"),
        (Placement(0.0, 0.0, 0.0), OTHER_SPAWN),
    )


def scenario(name: str, avatar: AvatarModel) -> Scenario:
    if name == "paper-loop":
        return paper_loop(avatar)
    if name == "sweep":
        sweep = ShoulderSweep(avatar.description.skeleton)
        stance = KeyframeMotion((Keyframe(0.0, STANCE),), avatar.description.skeleton)
        return Scenario("sweep", sweep, stance, (Placement(), Placement(2.0, 2.0, 0.0)))
    if name not in SITUATIONS:
        known = sorted([*SITUATIONS, "paper-loop", "sweep"])
        raise ConfigError(f"unknown scenario {name!r}; choose one of {known}")
    sit = SITUATIONS[name](avatar)
    return Scenario(name, sit.motion, sit.other_motion, (Placement(), sit.other))


def role_motion(name: str, role: str, avatar: AvatarModel) -> MotionSource:
    if name == "stance":
        return KeyframeMotion((Keyframe(0.0, STANCE),), avatar.description.skeleton)
    sc = scenario(name, avatar)
    if role not in ("actor", "other"):
        raise ConfigError(f"role must be actor or other, got {role!r}")
    return sc.actor if role == "actor" else sc.other
