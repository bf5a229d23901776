"""Retargeting: a motion on some source skeleton, replayed on a Pliant skeleton.

The source is a `SourceMotion`: joint names and parents, rest offsets, and
per-frame local rotations in the source's own axes and length unit. Nothing
about those axes or that unit is assumed; both are measured from the rest pose:

- Axes: "up" is the coordinate axis nearest the rest direction from the hips
  to the head (or neck, or chest); "left" is the rest vector from the right
  hip joint to the left one, made perpendicular to up; forward = left x up.
  This maps the source onto Pliant's +X forward, +Y left, +Z up.
- Scale: target leg length / source leg length (hip to knee to ankle, mean of
  both sides), for every length including the root's path. The source floor
  is taken to be at height 0; one constant height offset for the whole clip
  makes the target's lowest foot point, in the frames where the source's feet
  are lowest, sit as far above the target's own rest foot level as the
  source's lowest foot point sits above its floor (scaled): feet that touch
  the source floor touch Pliant's, whatever the two feet's shapes.
- Rest pose: the source rest pose need not be a T pose. For each mapped bone a
  constant correction K rotates the target bone's rest direction (its tail)
  onto the source bone's rest direction (towards the joint that the target's
  next bone maps to, else along the source's first-child chain or End Site).
  Per frame the target world rotation is (source world rotation) x K, and
  local = parent world^-1 x world. At the source's rest frame every target
  bone therefore points where its source bone points. The hips get K = 1:
  the axis conversion already aligns them.
- Unmapped source joints (e.g. CMU's LHipJoint, lowerneck) are not dropped:
  their rotations are part of every descendant's world rotation, so they land
  in the next mapped bone. Target bones nothing maps to stay identity and are
  left out of the clip.
- The root: the first frame's hips are put over the origin (x = y = 0, height
  kept) and the whole clip is turned about +Z so that the first frame faces +X.
"""

from __future__ import annotations

from collections.abc import Collection, Mapping
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from pliant.client.motion.fk import batch_positions
from pliant.client.motion.pose import Clip
from pliant.client.motion.quat_batch import qaxis, qbetween, qconj, qmul, qnormalize, qrot
from pliant.shared.errors import MotionError
from pliant.shared.joints import AXES, hinges_of
from pliant.shared.rotations import mat_to_quat
from pliant.shared.skeleton import BONE_PARENTS, Skeleton

Array = npt.NDArray[np.float64]

#: Bones a mapping must name: they fix the axes, the scale and the root.
NEEDED_BONES: tuple[str, ...] = (
    "hips",
    "leftUpperLeg",
    "rightUpperLeg",
    "leftLowerLeg",
    "rightLowerLeg",
    "leftFoot",
    "rightFoot",
)
_UP_BONES = ("head", "neck", "upperChest", "chest", "spine")
#: (limb, its hinged child): the limb's twist is chosen so that the child bends in the
#: plane its hinge allows (`_hinge_plane_twist`).
_HINGED = (
    ("leftUpperArm", "leftLowerArm"),
    ("rightUpperArm", "rightLowerArm"),
    ("leftUpperLeg", "leftLowerLeg"),
    ("rightUpperLeg", "rightLowerLeg"),
)


@dataclass(frozen=True)
class SourceMotion:
    """A skeletal animation in its own axes and units: what retargeting reads.

    Attributes:
        names: J joint names, unique.
        parents: (J,) parent index of each joint, -1 for joint 0 (the root);
            a parent precedes its children.
        offsets: (J, 3) rest position of each joint relative to its parent
            [source units]; row 0 is the root's rest position.
        tips: (J, 3) end of each leaf's bone relative to its joint (a BVH End
            Site) [source units], zeros where none.
        rotations: (F, J, 4) local rotations (w, x, y, z) relative to the
            parent's frame, source axes; all identity is the rest pose.
        root_positions: (F, 3) world position of joint 0 [source units, axes].
        frame_time: seconds between frames.
        source: where it came from, for messages.
    """

    names: tuple[str, ...]
    parents: tuple[int, ...]
    offsets: Array
    tips: Array
    rotations: Array
    root_positions: Array
    frame_time: float
    source: str = "<motion>"

    def __post_init__(self) -> None:
        j = len(self.names)
        f = self.root_positions.shape[0] if self.root_positions.ndim == 2 else -1
        if j == 0 or len(set(self.names)) != j:
            raise MotionError("joint names must be present and unique", self.source)
        if len(self.parents) != j or self.parents[0] != -1:
            raise MotionError("parents must list one parent per joint, -1 first", self.source)
        if any(not 0 <= p < i for i, p in enumerate(self.parents) if i > 0):
            raise MotionError("every joint's parent must come before it", self.source)
        shapes = {
            "offsets": (self.offsets.shape, (j, 3)),
            "tips": (self.tips.shape, (j, 3)),
            "rotations": (self.rotations.shape, (f, j, 4)),
            "root_positions": (self.root_positions.shape, (f, 3)),
        }
        for what, (got, want) in shapes.items():
            if got != want or f < 1:
                raise MotionError(f"{what} must have shape {want}, got {got}", self.source)
        for what, a in (("offsets", self.offsets), ("tips", self.tips)):
            if not np.all(np.isfinite(a)):
                raise MotionError(f"{what} are not all finite", self.source)
        bad = ~np.isfinite(self.rotations).all(axis=(1, 2)) | ~np.isfinite(self.root_positions).all(
            axis=1
        )
        if bad.any():
            raise MotionError(f"frame {int(np.argmax(bad))} has a non-finite value", self.source)
        if not (np.isfinite(self.frame_time) and self.frame_time > 0):
            raise MotionError(f"frame time must be positive, got {self.frame_time}", self.source)

    def rest_positions(self) -> Array:
        """(J, 3) joint positions at the rest pose [source units, axes]."""
        pos = np.zeros((len(self.names), 3))
        for i, p in enumerate(self.parents):
            pos[i] = self.offsets[i] if p < 0 else pos[p] + self.offsets[i]
        return pos

    def world_positions(self, world_rotations: Array) -> Array:
        """(F, J, 3) joint positions per frame [source units, axes], given world_rotations()."""
        out = np.empty((*world_rotations.shape[:2], 3))
        for i, p in enumerate(self.parents):
            if p < 0:
                out[:, i] = self.root_positions
            else:
                out[:, i] = out[:, p] + qrot(world_rotations[:, p], self.offsets[i])
        return out

    def world_rotations(self) -> Array:
        """(F, J, 4) world rotation of every joint per frame, source axes."""
        out = np.empty_like(self.rotations)
        for i, p in enumerate(self.parents):
            out[:, i] = self.rotations[:, i] if p < 0 else qmul(out[:, p], self.rotations[:, i])
        return out


def _is_ancestor(parents: tuple[int, ...], a: int, b: int) -> bool:
    """Whether joint a is a proper ancestor of joint b."""
    while b >= 0:
        b = parents[b]
        if b == a:
            return True
    return False


def _check_mapping(
    motion: SourceMotion, skeleton: Skeleton, mapping: Mapping[str, str]
) -> dict[str, int]:
    """Validate mapping; return target bone -> source joint index for bones the skeleton has."""
    index = {n: i for i, n in enumerate(motion.names)}
    src: dict[str, int] = {}
    for joint, bone in mapping.items():
        if joint not in index:
            raise MotionError(f"mapping names unknown source joint {joint!r}", motion.source)
        if bone not in BONE_PARENTS:
            raise MotionError(
                f"mapping sends {joint!r} to {bone!r}, not a VRM bone name", motion.source
            )
        if bone in src:
            raise MotionError(f"mapping sends two joints to {bone!r}", motion.source)
        if bone in skeleton:
            src[bone] = index[joint]
    missing = [b for b in NEEDED_BONES if b not in src]
    if missing:
        raise MotionError(f"mapping must name source joints for {missing}", motion.source)
    for b in skeleton.bones:
        if b.name not in src or b.parent is None:
            continue
        anc: str | None = b.parent
        while anc is not None and anc not in src:
            anc = skeleton.bone(anc).parent
        if anc is not None and not _is_ancestor(motion.parents, src[anc], src[b.name]):
            raise MotionError(
                f"mapping puts {motion.names[src[b.name]]!r} ({b.name}) below "
                f"{motion.names[src[anc]]!r} ({anc}), but it is not its descendant in the source",
                motion.source,
            )
    return src


def _axes(rest: Array, src: dict[str, int], source: str) -> tuple[Array, Array]:
    """(3, 3) matrix C taking source vectors to Pliant axes, and the source up (3,)."""
    hips = rest[src["hips"]]
    top = next((rest[src[b]] for b in _UP_BONES if b in src), None)
    if top is None or np.linalg.norm(top - hips) < 1e-9:
        top = 2.0 * hips - 0.5 * (rest[src["leftFoot"]] + rest[src["rightFoot"]])
    v = top - hips
    k = int(np.argmax(np.abs(v)))
    up = np.zeros(3)
    up[k] = 1.0 if v[k] >= 0 else -1.0
    left = rest[src["leftUpperLeg"]] - rest[src["rightUpperLeg"]]
    if "leftUpperArm" in src and "rightUpperArm" in src:
        left_arm = rest[src["leftUpperArm"]] - rest[src["rightUpperArm"]]
    else:
        left_arm = np.zeros(3)
    for cand in (left, left_arm):
        flat = cand - np.dot(cand, up) * up
        if np.linalg.norm(flat) > 1e-6 * max(float(np.linalg.norm(v)), 1e-9):
            left = flat / np.linalg.norm(flat)
            break
    else:
        raise MotionError("cannot tell left from right: the hip joints coincide at rest", source)
    forward = np.cross(left, up)
    return np.stack([forward, left, up]), up


def _leg_length(pos: Mapping[str, Array]) -> float:
    """Mean of both legs' hip-knee plus knee-ankle distances; pos: bone -> joint position (3,)."""
    total = 0.0
    for side in ("left", "right"):
        up, low, foot = pos[side + "UpperLeg"], pos[side + "LowerLeg"], pos[side + "Foot"]
        total += float(np.linalg.norm(low - up) + np.linalg.norm(foot - low))
    return total / 2.0


def _source_direction(motion: SourceMotion, rest: Array, j: int, toward: int | None) -> Array:
    """Rest direction (3,) of source joint j's bone [source axes]; may be zero."""
    eps = 1e-9 * max(float(np.abs(rest).max()), 1.0)
    v: Array
    if toward is not None:
        v = rest[toward] - rest[j]
        if np.linalg.norm(v) > eps:
            return v
    children: dict[int, list[int]] = {}
    for i, p in enumerate(motion.parents):
        children.setdefault(p, []).append(i)
    v, k = np.zeros(3), j
    while True:
        kids = children.get(k, [])
        if not kids:
            end: Array = v + motion.tips[k]
            return end
        k = kids[0]
        v = v + motion.offsets[k]
        if np.linalg.norm(v) > eps:
            return v


def _tail_child(skeleton: Skeleton, bone: str) -> str | None:
    """The child of bone whose offset runs along bone's tail (the bone's own end), if any."""
    tail = np.asarray(skeleton.bone(bone).tail)
    best, best_cos = None, 0.99
    for b in skeleton.bones:
        if b.parent != bone:
            continue
        off = np.asarray(b.offset)
        n = float(np.linalg.norm(off) * np.linalg.norm(tail))
        if n > 0 and float(np.dot(off, tail)) / n > best_cos:
            best, best_cos = b.name, float(np.dot(off, tail)) / n
    return best


def _subtree(parents: tuple[int, ...], j: int) -> list[int]:
    """Joint j and all its descendants."""
    out = [j]
    for i in range(j + 1, len(parents)):
        if parents[i] in out:
            out.append(i)
    return out


def _hinge_plane_twist(
    skeleton: Skeleton, limb: str, child: str, parent_w: Array, child_w: Array
) -> Array:
    """The twist (4,) about limb's own axis that puts child's bend in its hinge's plane.

    A direction-only rest correction leaves a limb's twist to chance (CMU's
    arms: 25 to 35 deg), and an elbow or knee, whose first hinge only bends in
    one plane of the limb, then loses whatever bend falls outside that plane.
    Per frame the child's direction in the limb's frame has an angle about the
    limb's axis, measured from the way the child's first hinge bends it (at the
    middle of its range); the twist is their circular mean, weighted by how far
    the child is bent (a straight limb says nothing about its plane).

    parent_w, child_w: (F, 4) world rotations of limb and child (Pliant axes).
    """
    u = np.asarray(skeleton.bone(limb).tail, dtype=np.float64)
    u = u / np.linalg.norm(u)
    tail = np.asarray(skeleton.bone(child).tail, dtype=np.float64)
    hinge = hinges_of(child)[0]
    mid = np.radians(0.5 * (hinge.range_deg[0] + hinge.range_deg[1]))
    bent = qrot(qaxis(hinge.axis, np.array(mid)), tail)
    f = bent - np.dot(bent, u) * u
    if np.linalg.norm(f) < 1e-9 or np.linalg.norm(np.cross(np.asarray(AXES[hinge.axis]), u)) < 1e-6:
        return np.array([1.0, 0.0, 0.0, 0.0])  # a twist hinge: any plane
    f = f / np.linalg.norm(f)
    g = np.cross(u, f)
    d = qrot(qconj(parent_w), qrot(child_w, np.broadcast_to(tail, (child_w.shape[0], 3))))
    perp = d - np.outer(d @ u, u)
    w = np.einsum("ij,ij->i", perp, perp)  # (F,) bend squared
    theta = float(np.arctan2(np.sum(w * (d @ g)), np.sum(w * (d @ f))))
    half = 0.5 * theta
    return np.array([np.cos(half), *(np.sin(half) * u)])


def _floor_offset(
    motion: SourceMotion,
    positions: Array,
    g: Array,
    up: Array,
    src: dict[str, int],
    skeleton: Skeleton,
    local: Mapping[str, Array],
    root: Array,
    scale: float,
) -> float:
    """Height [m] to add to the scaled root so that the feet go as low as the source's.

    Per frame, the source's lowest foot point (joints of both feet's subtrees
    and their End Sites; height above the source floor at 0, scaled) is
    compared with the target's (foot and toe joints and tail ends, above
    their height at the target's rest pose). The offset is the mean
    difference over the 5 % of frames where the source's feet are lowest,
    where they most surely stand on the floor.

    positions: (F, J, 3) source joint positions; g: (F, J, 4) source world
    rotations; up: (3,) source up; root: (F, 3) scaled root [m] without offset.
    """
    heights = []
    for side in ("left", "right"):
        for j in _subtree(motion.parents, src[side + "Foot"]):
            heights.append(positions[:, j] @ up)
            if np.any(motion.tips[j]):
                heights.append((positions[:, j] + qrot(g[:, j], motion.tips[j])) @ up)
    src_low = scale * np.min(heights, axis=0)
    feet = [b for b in ("leftFoot", "rightFoot", "leftToes", "rightToes") if b in skeleton]
    joints, tips = batch_positions(root, local, skeleton)
    tgt_low = np.min([joints[b][:, 2] for b in feet] + [tips[b][:, 2] for b in feet], axis=0)
    joints, tips = batch_positions(np.asarray(skeleton.bone("hips").offset), {}, skeleton)
    rest_low = min(min(float(joints[b][2]), float(tips[b][2])) for b in feet)
    firm = np.argsort(src_low)[: max(1, len(src_low) // 20)]
    return float(np.mean(src_low[firm] + rest_low - tgt_low[firm]))


def retarget(
    motion: SourceMotion,
    skeleton: Skeleton,
    mapping: Mapping[str, str],
    *,
    loop: bool = False,
    aligned: Collection[str] = (),
) -> Clip:
    """Replay motion on skeleton; mapping is source joint name -> VRM bone name.

    loop: the clip's loop flag. aligned: target bones known to have the same
    rest orientation in source and target (e.g. flat feet); they get no rest
    correction, like the hips.

    Returns a `Clip` over the mapped bones the skeleton has (in skeleton order),
    frame time and source copied from motion. Mapped bones the skeleton lacks
    are skipped (their rotation folds into the next mapped bone).

    Raises:
        MotionError: mapping names an unknown joint or bone, lacks one of
            `NEEDED_BONES`, or contradicts the source hierarchy.
    """
    src = _check_mapping(motion, skeleton, mapping)
    rest = motion.rest_positions()
    c, up = _axes(rest, src, motion.source)
    cq = mat_to_quat(c)
    src_leg = _leg_length({b: rest[i] for b, i in src.items()})
    if src_leg <= 1e-9:
        raise MotionError("the source legs have no length at rest", motion.source)
    target_rest = skeleton.rest_positions()
    scale = _leg_length(target_rest) / src_leg

    g = motion.world_rotations()
    w = qmul(qmul(cq, g), qconj(cq))  # source world rotations in Pliant axes, (F, J, 4)

    f = g.shape[0]
    world: dict[str, Array] = {}
    local: dict[str, Array] = {}
    for b in skeleton.bones:
        parent_world = world[b.parent] if b.parent is not None else None
        if b.name not in src:
            if parent_world is not None:
                world[b.name] = parent_world
            continue
        j = src[b.name]
        if b.parent is None or b.name in aligned:
            corr = np.array([1.0, 0.0, 0.0, 0.0])
        else:
            child = _tail_child(skeleton, b.name)
            toward = src.get(child) if child is not None else None
            d_src = c @ _source_direction(motion, rest, j, toward)
            corr = qbetween(np.asarray(b.tail), d_src)
        world[b.name] = qmul(w[:, j], corr)
        if parent_world is None:
            local[b.name] = world[b.name]
        else:
            local[b.name] = qmul(qconj(parent_world), world[b.name])

    for limb, child in _HINGED:
        if limb in src and child in src and limb in world and child in world:
            twist = _hinge_plane_twist(skeleton, limb, child, world[limb], world[child])
            world[limb] = qmul(world[limb], np.broadcast_to(twist, world[limb].shape))
            parent = skeleton.bone(limb).parent
            base = world[parent] if parent is not None else None
            local[limb] = world[limb] if base is None else qmul(qconj(base), world[limb])
            local[child] = qmul(qconj(world[limb]), world[child])

    # Root: the source hips' position per frame, scaled and in Pliant axes.
    positions = motion.world_positions(g)
    root = scale * (positions[:, src["hips"]] @ c.T)
    root[:, 2] += _floor_offset(motion, positions, g, up, src, skeleton, local, root, scale)

    # Start over the origin, facing +X.
    left0 = qrot(local["hips"][0], np.array([0.0, 1.0, 0.0]))
    yaw = float(np.arctan2(-left0[0], left0[1])) if np.hypot(left0[0], left0[1]) > 1e-9 else 0.0
    turn = qaxis("z", np.array(-yaw))
    root[:, :2] -= root[0, :2]
    root = qrot(np.broadcast_to(turn, (f, 4)), root)
    local["hips"] = qmul(turn, local["hips"])

    bones = tuple(b.name for b in skeleton.bones if b.name in local)
    rotations = qnormalize(np.stack([local[b] for b in bones], axis=1))
    return Clip(bones, root, rotations, motion.frame_time, loop=loop, source=motion.source)
