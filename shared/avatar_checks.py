"""Checks of an avatar description, before a model is built from it, and of the model built.

A description comes off the wire (Hello.avatar): every rule here says in words what is
wrong and names the bone, so that a client author can fix it from the message alone
(docs/protocol.md, "The avatar description"). Bounds are human, generously: an avatar
0.5 to 3 m tall, 10 to 300 kg, no bone longer than the avatar is tall, every joint at
rest within a box of the avatar's own size around it. A model that still came out
degenerate (a mass matrix that is not positive definite, gains or torque limits that
are not finite and non-negative) is refused by `check_model`.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any

import mujoco
import numpy as np

from pliant.shared.errors import SkeletonError

if TYPE_CHECKING:
    from pliant.shared.avatar import AvatarModel

MIN_HEIGHT_M, MAX_HEIGHT_M = 0.5, 3.0
MIN_MASS_KG, MAX_MASS_KG = 10.0, 300.0
MAX_BONES = 64
MAX_NAME = 64
#: No offset or tail longer than this fraction of the avatar's height.
MAX_BONE_FRACTION = 1.0
#: Every tail at least this fraction of the height long (colliders are sized along it),
#: and a foot's pointing forward (+X) by at least as much.
MIN_TAIL_FRACTION = 0.01
#: Every joint at rest lies within this fraction of the height of the hips, sideways
#: and forward, and between these fractions of the height above the floor.
MAX_SPREAD_FRACTION = 1.5
MIN_Z_FRACTION, MAX_Z_FRACTION = -0.25, 1.25
#: The smallest eigenvalue of the joint-space mass matrix at T pose [kg m^2] (or kg for
#: the root slides): below it MuJoCo calls the matrix "too close to singular".
MIN_INERTIA = 1e-7


def _number(value: object, what: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise SkeletonError(f"{what} must be a number, got {type(value).__name__}")
    x = float(value)
    if not math.isfinite(x):
        raise SkeletonError(f"{what} must be finite, got {value!r}")
    return x


def _vector(value: object, what: str) -> tuple[float, float, float]:
    if not isinstance(value, Sequence) or isinstance(value, str | bytes) or len(value) != 3:
        raise SkeletonError(f"{what} must be a list of 3 numbers [m]")
    x, y, z = (_number(v, what) for v in value)
    return x, y, z


def _text(value: object, what: str) -> str:
    if not isinstance(value, str) or not 1 <= len(value) <= MAX_NAME:
        raise SkeletonError(f"{what} must be a string of 1 to {MAX_NAME} characters")
    return value


def check_description(d: object) -> None:
    """Raise SkeletonError, naming the field or bone, unless `d` is a well-formed avatar
    description of human size and mass (the form `AvatarDescription.to_dict` writes)."""
    if not isinstance(d, Mapping):
        raise SkeletonError("an avatar description must be a map")
    known = {"name", "total_mass", "height", "bones", "colliders", "vrm"}  # colliders: collider.py
    unknown = sorted(str(k) for k in d if k not in known)
    if unknown:
        raise SkeletonError(f"unknown avatar fields {unknown}; known: {sorted(known)}")
    for key in ("height", "total_mass", "bones"):
        if key not in d:
            raise SkeletonError(f"the avatar description lacks {key!r}")
    if "name" in d:
        _text(d["name"], "avatar name")
    height = _number(d["height"], "height")
    if not MIN_HEIGHT_M <= height <= MAX_HEIGHT_M:
        raise SkeletonError(f"height {height} m is outside [{MIN_HEIGHT_M}, {MAX_HEIGHT_M}] m")
    mass = _number(d["total_mass"], "total_mass")
    if not MIN_MASS_KG <= mass <= MAX_MASS_KG:
        raise SkeletonError(f"total_mass {mass} kg is outside [{MIN_MASS_KG}, {MAX_MASS_KG}] kg")
    bones = d["bones"]
    if not isinstance(bones, Sequence) or isinstance(bones, str | bytes):
        raise SkeletonError("bones must be a list of {name, parent, offset, tail} maps")
    if not 1 <= len(bones) <= MAX_BONES:
        raise SkeletonError(f"an avatar has 1 to {MAX_BONES} bones, not {len(bones)}")
    longest = MAX_BONE_FRACTION * height
    rest: dict[str, np.ndarray] = {}
    cols = d.get("colliders", ())
    # a bone with a collider fitted to a mesh (shared/vrm) is not sized along its tail
    fitted = (
        {c.get("bone") for c in cols if isinstance(c, Mapping)}
        if isinstance(cols, Sequence)
        else set()
    )
    for i, b in enumerate(bones):
        _check_bone(b, i, height, longest, rest, fitted)


def _check_bone(
    b: Any, i: int, height: float, longest: float, rest: dict[str, np.ndarray], fitted: set[Any]
) -> None:
    if not isinstance(b, Mapping):
        raise SkeletonError(f"bones[{i}] must be a map of name, parent, offset and tail")
    name = _text(b.get("name"), f"bones[{i}].name")
    for key in ("parent", "offset", "tail"):
        if key not in b:
            raise SkeletonError(f"bone {name!r} lacks {key!r}")
    extra = sorted(str(k) for k in b if k not in ("name", "parent", "offset", "tail"))
    if extra:
        raise SkeletonError(f"bone {name!r} has unknown fields {extra}")
    parent = b["parent"]
    if parent is not None:
        parent = _text(parent, f"bone {name!r}: parent")
    offset = np.array(_vector(b["offset"], f"bone {name!r}: offset"))
    tail = np.array(_vector(b["tail"], f"bone {name!r}: tail"))
    for what, v in (("offset", offset), ("tail", tail)):
        length = float(np.linalg.norm(v))
        if (parent is not None or what == "tail") and length > longest:
            raise SkeletonError(
                f"bone {name!r}: its {what} is {length:.4g} m long, more than the "
                f"avatar's height ({height} m)"
            )
    shortest = MIN_TAIL_FRACTION * height
    if name not in fitted and float(np.linalg.norm(tail)) < shortest:
        raise SkeletonError(
            f"bone {name!r}: its tail is shorter than {shortest:.3g} m (1 % of the height); "
            "the colliders are sized along it"
        )
    if name not in fitted and name.endswith("Foot") and tail[0] < shortest:
        raise SkeletonError(
            f"bone {name!r}: its tail must point forward (+X) by at least {shortest:.3g} m, "
            "from the ankle to the toes"
        )
    if parent is None:
        joint = offset
    elif parent in rest:
        joint = rest[parent] + offset
    else:
        return  # the skeleton's own check names the missing or misplaced parent
    rest[name] = joint
    hips = next(iter(rest.values()))
    spread = MAX_SPREAD_FRACTION * height
    lo, hi = MIN_Z_FRACTION * height, MAX_Z_FRACTION * height
    if parent is None:
        if not (abs(joint[0]) <= spread and abs(joint[1]) <= spread and lo <= joint[2] <= hi):
            raise SkeletonError(
                f"bone {name!r}: the root's offset {joint.round(4).tolist()} m puts it outside "
                f"its play space (|x|, |y| <= {spread:.3g} m, z in [{lo:.3g}, {hi:.3g}] m)"
            )
    elif not (
        abs(joint[0] - hips[0]) <= spread
        and abs(joint[1] - hips[1]) <= spread
        and lo <= joint[2] <= hi
    ):
        raise SkeletonError(
            f"bone {name!r}: its joint at rest, {joint.round(4).tolist()} m, lies outside the "
            f"avatar ({spread:.3g} m around the root, {lo:.3g} to {hi:.3g} m above the floor)"
        )


def check_model(avatar: AvatarModel) -> None:
    """Raise SkeletonError unless the built model is one the room can step: finite,
    non-negative gains and torque limits, a positive mass per body and a mass matrix at
    T pose that is positive definite (smallest eigenvalue >= MIN_INERTIA)."""
    for what, values in (
        ("torque limits", avatar.torque_limit),
        ("gains kp", avatar.kp),
        ("gains kv", avatar.kv),
    ):
        bad = ~(np.isfinite(values) & (values >= 0.0))
        if bad.any():
            j = int(np.flatnonzero(bad)[0])
            dof = avatar.dofs[j]
            raise SkeletonError(
                f"bone {dof.bone!r}: the model's {what} are not finite and >= 0 "
                f"(joint {dof.name}); check its offset, tail and the total mass"
            )
    model, data = avatar.compile()
    light = np.flatnonzero(model.body_mass[1:] <= 0.0)
    if light.size:
        raise SkeletonError(f"bone {avatar.bodies[int(light[0])]!r} has no mass")
    mujoco.mj_forward(model, data)
    full = np.zeros((model.nv, model.nv))
    mujoco.mj_fullM(model, data, full)
    eig, vec = np.linalg.eigh(full)
    if not np.isfinite(eig).all() or eig[0] < MIN_INERTIA:
        j = int(np.argmax(np.abs(vec[:, 0])))
        dof = avatar.dofs[j]
        raise SkeletonError(
            f"bone {dof.bone!r}: the model's mass matrix is singular at joint {dof.name} "
            f"(smallest inertia {eig[0]:.3g}); check its offset and tail"
        )
