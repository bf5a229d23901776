"""The avatar as a MuJoCo model: bodies per bone, hinge joints, primitive colliders, PD servos.

`build_avatar(description)` turns an avatar description (a skeleton and a
mass) into an `AvatarModel`: the MJCF text, its content hash, the DoF
layout, the main simulation's gains and the per-DoF torque limits. The same
description always gives the same bytes and hash on every machine (numbers
are rounded before they enter the model), so server and client can compare
hashes.

Model choices:
- the root (hips) has three slides and three hinges rather than a free
  joint, so that its position/orientation servos are scalar and stay
  implicit under the `discrete` integrator at the tracking gains;
- every other DoF is a hinge with a human range of motion (joints.py);
- colliders are capsules, a sphere (head) and boxes (hands, feet), sized
  from the bones to stay inside a human outline;
- masses follow de Leva (1996) (anthropometry.py), 50 kg by default;
- every body carries gravity compensation (`gravcomp` 1): the controller
  evaluates gravity at the main simulation's own state (see control/);
  baselines that must not have it switch it off at run time;
- an avatar's bodies do not collide with each other (`_excluded_pairs`),
  only with the floor, props and other avatars;
- the feet's contacts engage 1 mm inside a surface (`FOOT_MARGIN`), so that
  soles resting on the floor do not touch it every step.
"""

from __future__ import annotations

import functools
import hashlib
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import mujoco
import numpy as np
import numpy.typing as npt

from pliant.shared.anthropometry import segment_masses
from pliant.shared.avatar_checks import check_description
from pliant.shared.collider import Collider
from pliant.shared.config import GainConfig
from pliant.shared.errors import ConfigError, SkeletonError
from pliant.shared.gains import avatar_gains, joint_inertia
from pliant.shared.joints import (
    AXES,
    ROOT_DOFS,
    ROOT_HINGES,
    ROOT_SLIDES,
    hinges_of,
    joint_name,
)
from pliant.shared.portable_mjcf import portable_mjcf
from pliant.shared.rotations import EulerBatch
from pliant.shared.skeleton import Bone, Skeleton, default_skeleton

Array = npt.NDArray[np.float64]

TIMESTEP = 0.002  # [s] the paper-faithful default step
#: Contact softness of every collider: a time constant of two steps (MuJoCo's
#: stiffest stable choice) keeps interpenetration of a 5 m/s hit to millimetres.
CONTACT_SOLREF = (0.004, 1.0)
CONTACT_SOLIMP = (0.95, 0.99, 0.001, 0.5, 2.0)
#: Contact margin of the feet and toes [m]: negative, so a foot's contact engages only
#: once it is 1 mm inside a surface. The soles rest exactly on the floor, and the
#: avatar is held by its root servo and gravity compensation, not by the floor: without
#: this, resting feet graze the floor every step (90 % of a 32-avatar room's contacts),
#: which costs Newton iterations and adds a disturbance the contact-free tracking
#: simulation knows nothing of. A foot pushed further in meets the floor as before.
FOOT_MARGIN = -0.001
#: Feedforward bounds (see `_torque_limit`): angular acceleration [rad/s^2] of a joint's
#: moved inertia, linear acceleration [m/s^2] of the whole body, and the tracking
#: error [rad, m] at the tracking gains that a client may ask for. Above what any clip
#: needs (`pliant bench motion`, `ff_clamped_steps`), so that free motion is never
#: clamped.
ANGULAR_ACCEL_LIMIT = 20000.0
ROOT_ACCEL_LIMIT = 300.0
TRACKING_ERROR_LIMIT = 0.15
TRACKING_SLIDE_LIMIT = 0.01
_DIGITS = 6  # rounding of every number written into the model


def _r(x: float) -> float:
    return round(float(x), _DIGITS)


def _rv(v: Array | tuple[float, ...] | list[float]) -> list[float]:
    return [_r(x) for x in v]


def _is_sha256(text: str) -> bool:
    return len(text) == 64 and all(c in "0123456789abcdef" for c in text)


@dataclass(frozen=True)
class AvatarDescription:
    """What a client says its avatar is: a skeleton and a total mass [kg].

    `colliders`, where given (fitted to a mesh: shared/vrm/), replace the rule
    colliders of their bones; at most one per bone. `vrm`: the SHA-256 (hex) of the
    VRM file it was read from, under which the server serves that file to pages.
    """

    skeleton: Skeleton = field(default_factory=default_skeleton)
    total_mass: float = 50.0
    name: str = "avatar"
    colliders: tuple[Collider, ...] = ()
    vrm: str | None = None

    def __post_init__(self) -> None:
        if self.vrm is not None and not _is_sha256(self.vrm):
            raise SkeletonError("vrm must be a SHA-256 digest: 64 lowercase hex digits")
        if not (np.isfinite(self.total_mass) and 1.0 <= self.total_mass <= 500.0):
            raise ConfigError(f"total_mass = {self.total_mass!r} is out of range [1, 500] kg")
        bones = [c.bone for c in self.colliders]
        if len(set(bones)) != len(bones) or not all(b in self.skeleton for b in bones):
            raise SkeletonError("colliders: one at most per bone, and only the skeleton's bones")

    def to_dict(self) -> dict[str, Any]:
        """A JSON-safe mapping (the form a hello message carries)."""
        return {
            "name": self.name,
            "total_mass": _r(self.total_mass),
            "height": _r(self.skeleton.height),
            "bones": [
                {"name": b.name, "parent": b.parent, "offset": _rv(b.offset), "tail": _rv(b.tail)}
                for b in self.skeleton.bones
            ],
            **({"colliders": [c.to_dict() for c in self.colliders]} if self.colliders else {}),
            **({"vrm": self.vrm} if self.vrm is not None else {}),
        }

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> AvatarDescription:
        check_description(d)  # in words, naming the bone (avatar_checks)
        try:
            bones = tuple(
                Bone(
                    str(b["name"]),
                    None if b["parent"] is None else str(b["parent"]),
                    tuple(float(x) for x in b["offset"]),  # type: ignore[arg-type]
                    tuple(float(x) for x in b["tail"]),  # type: ignore[arg-type]
                )
                for b in d["bones"]
            )
            for b in bones:
                if len(b.offset) != 3 or len(b.tail) != 3:
                    raise SkeletonError(f"bone {b.name!r}: offset and tail need 3 numbers")
            skel = Skeleton(bones, float(d["height"]), str(d.get("name", "avatar")))
            cols = tuple(Collider.from_dict(c) for c in d.get("colliders", ()))
            vrm = d.get("vrm")
            name = str(d.get("name", "avatar"))
            return cls(skel, float(d["total_mass"]), name, cols, None if vrm is None else str(vrm))
        except (KeyError, TypeError, ValueError) as e:
            if isinstance(e, SkeletonError | ConfigError):
                raise
            raise SkeletonError(f"bad avatar description: {e!r}") from None


@dataclass(frozen=True)
class Dof:
    """One degree of freedom: joint name, bone, kind ("slide"/"hinge"), axis, range [rad or m]."""

    name: str
    bone: str
    kind: str
    axis: str
    range: tuple[float, float] | None


@dataclass(frozen=True)
class AvatarModel:
    """A built avatar.

    Attributes:
        description: what it was built from.
        mjcf: the model as MJCF text (one avatar, a floor-less world).
        hash: sha256 hex digest of the MJCF bytes.
        dofs: (nv,) DoF layout, root first; joint i drives qpos[i] and qvel[i].
            qpos = 0 is the T pose; the root slides hold the hips' displacement
            from their rest position.
        kp, kv: (nv,) main-simulation gains at k_stiff = 1.
        inertia: (nv,) moved inertia per DoF at T pose [kg m^2] (root slides: total mass).
        torque_limit: (nv,) bound on the feedforward torque a client may send.
        bodies: names of the bodies (bones), in model order.
        gains: the configuration the gains came from.
    """

    description: AvatarDescription
    mjcf: str
    hash: str
    dofs: tuple[Dof, ...]
    kp: Array
    kv: Array
    inertia: Array
    torque_limit: Array
    bodies: tuple[str, ...]
    gains: GainConfig

    @property
    def nv(self) -> int:
        return len(self.dofs)

    @property
    def joint_names(self) -> tuple[str, ...]:
        return tuple(d.name for d in self.dofs)

    def compile(self) -> tuple[mujoco.MjModel, mujoco.MjData]:
        model = mujoco.MjModel.from_xml_string(self.mjcf)
        return model, mujoco.MjData(model)

    def spec(self) -> mujoco.MjSpec:
        return mujoco.MjSpec.from_string(self.mjcf)

    @functools.cached_property
    def euler(self) -> EulerBatch:
        """Bone rotations <-> this avatar's hinge angles (root hinges first)."""
        bones = self.description.skeleton.names
        axes = ["".join(ROOT_HINGES)] + ["".join(h.axis for h in hinges_of(b)) for b in bones[1:]]
        return EulerBatch(axes)

    @functools.cached_property
    def unlimited_hinges(self) -> Array:
        """(nv - 3,) which hinges have no range (the root's), for unwrapping."""
        return np.array([d.range is None for d in self.dofs[3:]])

    @functools.cached_property
    def limits(self) -> tuple[Array, Array]:
        """(nv,) lower and upper joint limits (infinite for the root)."""
        lo = np.array([d.range[0] if d.range else -np.inf for d in self.dofs])
        hi = np.array([d.range[1] if d.range else np.inf for d in self.dofs])
        return lo, hi

    def clamp(self, q: Array) -> Array:
        lo, hi = self.limits
        out: Array = np.minimum(np.maximum(q, lo), hi)  # np.clip costs 3x more on (nv,)
        return out

    @functools.cached_property
    def torque_bounds(self) -> tuple[Array, Array]:
        """(nv,) lower and upper bounds of the feedforward torque (-limit, limit)."""
        return -self.torque_limit, self.torque_limit.copy()

    def rest_qpos(self) -> Array:
        """qpos of the T pose: zero (the root slides measure the hips' displacement from rest)."""
        return np.zeros(self.nv)

    def root_rest_position(self) -> Array:
        """World position of the hips at rest [m] (the avatar's own frame)."""
        return np.asarray(self.description.skeleton.bone("hips").offset, dtype=np.float64)


# --- geometry ---------------------------------------------------------------


def _collider(bone: Bone, s: float, joint_z: float) -> dict[str, Any]:
    """Collider of a bone: MuJoCo geom attributes.

    s = height / 1.6 m; joint_z: the bone's joint height above the floor at rest [m]
    (feet and toes are placed to rest flat on the floor).
    """
    tail = np.asarray(bone.tail)
    length = float(np.linalg.norm(tail))
    u = tail / length if length > 0 else np.array([0.0, 0.0, 1.0])
    n = bone.name
    side = 1.0 if n.startswith("left") else -1.0

    def capsule(r: float, a: float, b: float) -> dict[str, Any]:
        return {"type": "capsule", "size": [r, 0, 0], "fromto": [*(u * a), *(u * b)]}

    if n == "hips":
        return {
            "type": "capsule",
            "size": [0.10 * s, 0, 0],
            "fromto": [0, -0.07 * s, -0.01 * s, 0, 0.07 * s, -0.01 * s],
        }
    if n in ("spine", "chest", "upperChest"):
        r, half = {"spine": (0.09, 0.06), "chest": (0.095, 0.065), "upperChest": (0.10, 0.075)}[n]
        z = 0.5 * length
        return {
            "type": "capsule",
            "size": [r * s, 0, 0],
            "fromto": [0, -half * s, z, 0, half * s, z],
        }
    if n == "neck":
        return capsule(0.05 * s, 0.1 * length, 0.9 * length)
    if n == "head":
        return {"type": "sphere", "size": [0.09 * s, 0, 0], "pos": [0.01 * s, 0, 0.075 * s]}
    if n.endswith("Shoulder"):
        return capsule(0.04 * s, 0.15 * length, 0.75 * length)
    if n.endswith("UpperArm"):
        return capsule(0.045 * s, 0.08 * length, 0.92 * length)
    if n.endswith("LowerArm"):
        return capsule(0.037 * s, 0.08 * length, 0.92 * length)
    if n.endswith("Hand"):
        return {
            "type": "box",
            "size": [0.045 * s, 0.5 * length, 0.016 * s],
            "pos": [0, side * 0.5 * length, 0],
        }
    if n.endswith("UpperLeg"):
        return capsule(0.065 * s, 0.08 * length, 0.92 * length)
    if n.endswith("LowerLeg"):
        return capsule(0.05 * s, 0.06 * length, 0.92 * length)
    if n.endswith("Foot"):
        # a box from the heel to the toe joint, its sole on the floor at rest
        half_h = 0.5 * min(max(joint_z, 0.02 * s), 0.05 * s)
        fx0, fx1 = -0.05 * s, float(tail[0])
        return {
            "type": "box",
            "size": [0.5 * (fx1 - fx0), 0.045 * s, half_h],
            "pos": [0.5 * (fx0 + fx1), 0, -joint_z + half_h],
        }
    if n.endswith("Toes"):
        half_h = 0.5 * min(max(joint_z, 0.01 * s), 0.025 * s)
        return {
            "type": "box",
            "size": [0.5 * length, 0.04 * s, half_h],
            "pos": [0.5 * length, 0, -joint_z + half_h],
        }
    raise SkeletonError(f"no collider rule for bone {n!r}")  # pragma: no cover


_GEOM_TYPES = {
    "capsule": mujoco.mjtGeom.mjGEOM_CAPSULE,
    "sphere": mujoco.mjtGeom.mjGEOM_SPHERE,
    "box": mujoco.mjtGeom.mjGEOM_BOX,
}


def _excluded_pairs(skeleton: Skeleton) -> list[tuple[str, str]]:
    """Every pair of the avatar's own bodies but parent-child (which MuJoCo skips itself).

    An avatar does not collide with itself: the performer's own body already keeps
    its limbs apart, so a self-contact can only disagree with the performer. Real
    clips retargeted to these colliders put a hand up to 10 cm into the hips (the
    CMU clip: 16 body pairs) and a foot 65 mm through the other shin (the bundled
    punch): against its own body the main simulation parted from the tracking
    simulation, which sees only the floor, by 0.03 to 0.07 rad RMS, up to 65 deg
    (`pliant bench motion`). Contacts with other avatars and props are untouched.
    """
    parent = {b.name: b.parent for b in skeleton.bones}
    names = skeleton.names
    pairs: list[tuple[str, str]] = []
    for i, a in enumerate(names):
        for b in names[i + 1 :]:
            if parent[a] != b and parent[b] != a:
                pairs.append((a, b))
    return pairs


def _build_spec(
    desc: AvatarDescription, kp: Array | None, kv: Array | None
) -> tuple[mujoco.MjSpec, list[Dof]]:
    skel = desc.skeleton
    s = skel.height / 1.6
    masses = segment_masses(skel, desc.total_mass)
    spec = mujoco.MjSpec()
    spec.modelname = desc.name
    spec.compiler.degree = False
    spec.compiler.autolimits = True
    spec.option.timestep = TIMESTEP
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_DISCRETE
    spec.option.solver = mujoco.mjtSolver.mjSOL_NEWTON

    rest_z = {name: float(p[2]) for name, p in skel.rest_positions().items()}
    fitted = {c.bone: c.geom() for c in desc.colliders}
    dofs: list[Dof] = []
    bodies: dict[str, Any] = {}
    for bone in skel.bones:
        parent_body = spec.worldbody if bone.parent is None else bodies[bone.parent]
        body = parent_body.add_body(name=bone.name, pos=_rv(bone.offset))
        body.gravcomp = 1.0
        bodies[bone.name] = body
        if bone.parent is None:
            for ax in ROOT_SLIDES:
                name = f"hips_t{ax}"
                body.add_joint(name=name, type=mujoco.mjtJoint.mjJNT_SLIDE, axis=list(AXES[ax]))
                dofs.append(Dof(name, bone.name, "slide", ax, None))
            for ax in ROOT_HINGES:
                name = joint_name("hips", ax)
                body.add_joint(name=name, type=mujoco.mjtJoint.mjJNT_HINGE, axis=list(AXES[ax]))
                dofs.append(Dof(name, bone.name, "hinge", ax, None))
        else:
            for h in hinges_of(bone.name):
                name = joint_name(bone.name, h.axis)
                rng = (_r(np.deg2rad(h.range_deg[0])), _r(np.deg2rad(h.range_deg[1])))
                body.add_joint(
                    name=name,
                    type=mujoco.mjtJoint.mjJNT_HINGE,
                    axis=list(AXES[h.axis]),
                    range=list(rng),
                )
                dofs.append(Dof(name, bone.name, "hinge", h.axis, rng))
        g = fitted.get(bone.name) or _collider(bone, s, rest_z[bone.name])
        geom = body.add_geom(name=f"{bone.name}_geom", type=_GEOM_TYPES[g["type"]])
        geom.size = _rv(g["size"])
        if "fromto" in g:
            geom.fromto = _rv(g["fromto"])
        if "pos" in g:
            geom.pos = _rv(g["pos"])
        geom.mass = _r(masses[bone.name])
        geom.friction = [0.8, 0.005, 0.0001]
        geom.condim = 3
        geom.solref = list(CONTACT_SOLREF)
        geom.solimp = list(CONTACT_SOLIMP)
        if bone.name.endswith(("Foot", "Toes")):
            geom.margin = FOOT_MARGIN
        geom.rgba = [0.85, 0.62, 0.48, 1.0]

    for a, b in _excluded_pairs(skel):
        spec.add_exclude(bodyname1=a, bodyname2=b)

    for i, d in enumerate(dofs):
        act = spec.add_actuator(name=d.name, target=d.name, trntype=mujoco.mjtTrn.mjTRN_JOINT)
        p = 1.0 if kp is None else float(kp[i])
        v = 0.0 if kv is None else float(kv[i])
        act.set_to_position(kp=_r(p), kv=_r(v))
    return spec, dofs


def moved_inertia(model: mujoco.MjModel) -> Array:
    """(nv,) moment of inertia about each DoF of everything it moves, at qpos0 [kg m^2].

    For a hinge this is the diagonal of the joint-space inertia matrix (the
    subtree's inertia about the axis); for a slide, the subtree's mass.
    Armature is excluded.
    """
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    full = np.zeros((model.nv, model.nv))
    mujoco.mj_fullM(model, data, full)
    out: Array = np.diag(full).copy() - model.dof_armature
    return out


def _torque_limit(
    model: mujoco.MjModel,
    inertia: Array,
    total_mass: float,
    groups: list[str],
    kp_track: Array,
) -> Array:
    """Bound (nv,) on the feedforward [N for the root slides, N m for every hinge].

    The feedforward is what the tracking simulation's servo needs, so the bound
    follows its gains: kp_track (nv,) times the tracking error it may reach
    (TRACKING_ERROR_LIMIT [rad], TRACKING_SLIDE_LIMIT [m] at the root), which
    covers a sole meeting the floor, whose reaction the servo fights at x1000
    gains, on top of ANGULAR_ACCEL_LIMIT on the joint's moved inertia and the
    subtree's whole weight on its lever. The inertia is the one the gains use (a
    ball joint's largest, `joint_inertia`): a hinge that twists at T pose swings
    the limb once the arm is raised. Root slides: ROOT_ACCEL_LIMIT on the whole
    mass plus its weight.
    """
    g = 9.81
    shared = inertia.copy()
    shared[ROOT_DOFS:] = joint_inertia(inertia[ROOT_DOFS:], groups[ROOT_DOFS:])
    lim = ANGULAR_ACCEL_LIMIT * shared
    lim[:3] = total_mass * (ROOT_ACCEL_LIMIT + g)  # root slides [N]
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    for j in range(3, model.nv):
        body = model.dof_bodyid[j]
        anchor = data.xanchor[model.dof_jntid[j]]
        lever = 0.0
        for b in range(body, model.nbody):
            # bodies of the subtree follow their root in model order
            if b != body and model.body_rootid[b] != model.body_rootid[body]:
                break
            if _is_descendant(model, b, body):
                lever += model.body_mass[b] * float(np.linalg.norm(data.xipos[b] - anchor))
        lim[j] += g * lever
    lim[:3] += kp_track[:3] * TRACKING_SLIDE_LIMIT
    lim[3:] += kp_track[3:] * TRACKING_ERROR_LIMIT
    return np.round(lim, 3)


def _is_descendant(model: mujoco.MjModel, b: int, ancestor: int) -> bool:
    while b > ancestor:
        b = model.body_parentid[b]
    return b == ancestor


def build_avatar(
    description: AvatarDescription | None = None, gains: GainConfig | None = None
) -> AvatarModel:
    """Build the avatar model (two compiles: inertias first, then the gains)."""
    desc = description or AvatarDescription()
    cfg = gains or GainConfig(total_mass=desc.total_mass)
    spec, dofs = _build_spec(desc, None, None)
    model = spec.compile()
    inertia = moved_inertia(model)
    kp, kv = avatar_gains(inertia, cfg, [d.bone for d in dofs])
    kp, kv = np.round(kp, _DIGITS), np.round(kv, _DIGITS)
    spec, dofs = _build_spec(desc, kp, kv)
    mjcf = portable_mjcf(spec.to_xml())  # loads in the browser's MuJoCo 3.x too
    model = mujoco.MjModel.from_xml_string(mjcf)
    groups = [d.bone for d in dofs]
    limit = _torque_limit(model, inertia, desc.total_mass, groups, kp * cfg.tracking_scale)
    bodies = tuple(model.body(i).name for i in range(1, model.nbody))
    digest = hashlib.sha256(mjcf.encode()).hexdigest()
    return AvatarModel(desc, mjcf, digest, tuple(dofs), kp, kv, inertia, limit, bodies, cfg)
