"""DeepMimic motion clips (as shipped with pybullet), retargeted onto a Pliant skeleton.

The file is JSON: {"Loop": "wrap" | "none", "Frames": [[44 numbers], ...]}.
Each frame: duration [s]; root position (x, y, z) [m]; then quaternions
(w, x, y, z) for root (world), chest, neck, right hip, a right knee angle
[rad], right ankle, right shoulder, a right elbow angle [rad], and the same
for the left side; each joint's rotation is relative to its parent.

The character is pybullet's `humanoid.urdf` loaded with a global scale of
0.25: y up, +x forward (it walks along +x), +z to its right. Its rest pose
has the arms hanging straight down (the elbow offsets point down from the
shoulders) and the feet flat. Knees and elbows turn about their joint's z.

Mapping onto Pliant: root -> hips, chest -> spine, chest, upperChest (a
third of the chest rotation each, so the neck and head keep their world
orientation), neck -> neck, hips / knees / ankles -> upper legs / lower legs
/ feet, shoulders / elbows -> upper arms / lower arms. Head, shoulders
(clavicles), hands and toes are not driven (identity). The arms get the
usual rest-pose correction (`pliant.client.motion.retarget`); lengths are
scaled by the ratio of leg lengths.
"""

from __future__ import annotations

import json
import math
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from pliant.client.motion.pose import Clip
from pliant.client.motion.quat_batch import qaxis, qpow
from pliant.client.motion.retarget import SourceMotion, retarget
from pliant.shared.errors import MotionError
from pliant.shared.skeleton import BONE_NAMES, Skeleton, default_skeleton

Array = npt.NDArray[np.float64]

#: pybullet's global scale for humanoid.urdf.
URDF_SCALE = 0.25
FRAME_SIZE = 44
#: Largest |norm - 1| of a quaternion in the file renormalised without a word:
#: pybullet's own punch clip has neck quaternions of norm down to 0.917. Beyond it
#: the quaternion is still renormalised (a stock clip of the same collection has hip
#: quaternions of norm down to 0.58, smooth once normalised), with a warning that
#: counts them; only a norm under QUAT_MIN_NORM (zero: no rotation at all) is refused.
QUAT_TOLERANCE = 0.1
QUAT_MIN_NORM = 1e-6


class UnnormalisedWarning(UserWarning):
    """A clip's quaternions were far from unit length and were renormalised."""


# name, parent, offset from the parent's joint (URDF units, y up), first column,
# kind ("q": quaternion, "z": an angle about the joint's z), Pliant bone.
_JOINTS: tuple[tuple[str, int, tuple[float, float, float], int, str, str], ...] = (
    ("root", -1, (0.0, 0.0, 0.0), 4, "q", "hips"),
    ("chest", 0, (0.0, 0.944604, 0.0), 8, "q", "spine"),
    ("neck", 1, (0.0, 0.895576, 0.0), 12, "q", "neck"),
    ("right_hip", 0, (0.0, 0.0, 0.339548), 16, "q", "rightUpperLeg"),
    ("right_knee", 3, (0.0, -1.686184, 0.0), 20, "z", "rightLowerLeg"),
    ("right_ankle", 4, (0.0, -1.639480, 0.0), 21, "q", "rightFoot"),
    ("right_shoulder", 1, (-0.0962, 0.974, 0.73244), 25, "q", "rightUpperArm"),
    ("right_elbow", 6, (0.0, -1.099152, 0.0), 29, "z", "rightLowerArm"),
    ("left_hip", 0, (0.0, 0.0, -0.339548), 30, "q", "leftUpperLeg"),
    ("left_knee", 8, (0.0, -1.686184, 0.0), 34, "z", "leftLowerLeg"),
    ("left_ankle", 9, (0.0, -1.639480, 0.0), 35, "q", "leftFoot"),
    ("left_shoulder", 1, (-0.0962, 0.974, -0.73244), 39, "q", "leftUpperArm"),
    ("left_elbow", 11, (0.0, -1.099152, 0.0), 43, "z", "leftLowerArm"),
)
# Ends of the leaf bones (URDF units): head centre, front of the foot's sole, wrist.
_TIPS = {
    "neck": (0.0, 0.7, 0.0),
    "right_ankle": (0.534, -0.2, 0.0),
    "left_ankle": (0.534, -0.2, 0.0),
    "right_elbow": (0.0, -1.035788, 0.0),
    "left_elbow": (0.0, -1.035788, 0.0),
}
MAPPING: dict[str, str] = {j[0]: j[5] for j in _JOINTS}
_SPINE = ("spine", "chest", "upperChest")


def _frame_lines(text: str) -> list[int]:
    """1-based line on which each frame's '[' opens (empty if the layout is not found)."""
    key = text.find('"Frames"')
    start = text.find("[", key) if key >= 0 else -1
    if start < 0:
        return []
    out, depth, line = [], 0, text.count("\n", 0, start) + 1
    for ch in text[start:]:
        if ch == "\n":
            line += 1
        elif ch == "[":
            depth += 1
            if depth == 2:
                out.append(line)
        elif ch == "]":
            depth -= 1
            if depth == 0:
                break
    return out


def _parse(text: str, source: str) -> tuple[Array, bool]:
    """Validated (F, 44) frame table and the loop flag."""
    try:
        data: Any = json.loads(text)
    except json.JSONDecodeError as e:
        raise MotionError(f"malformed JSON: {e.msg} (column {e.colno})", source, e.lineno) from None
    if not isinstance(data, dict) or not isinstance(data.get("Frames"), list):
        raise MotionError("expected a JSON object with a 'Frames' list", source)
    frames: list[Any] = data["Frames"]
    if not frames:
        raise MotionError("'Frames' is empty", source)
    starts = _frame_lines(text)

    def line(i: int) -> int | None:
        return starts[i] if i < len(starts) else None

    for i, fr in enumerate(frames):
        if not isinstance(fr, list) or len(fr) != FRAME_SIZE:
            n = len(fr) if isinstance(fr, list) else type(fr).__name__
            raise MotionError(f"frame {i} has {n} values, expected {FRAME_SIZE}", source, line(i))
        for k, v in enumerate(fr):
            if isinstance(v, bool) or not isinstance(v, int | float):
                raise MotionError(f"frame {i}, value {k}: {v!r} is not a number", source, line(i))
            if not math.isfinite(v):
                raise MotionError(f"frame {i}, value {k} is {v}", source, line(i))
    table = np.array(frames, dtype=np.float64)
    for name, _, _, col, kind, _ in _JOINTS:
        if kind != "q":
            continue
        norms = np.linalg.norm(table[:, col : col + 4], axis=1)
        zero = norms < QUAT_MIN_NORM
        if zero.any():
            i = int(np.argmax(zero))
            raise MotionError(f"frame {i}: {name} rotation is a zero quaternion", source, line(i))
        far = np.abs(norms - 1.0) > QUAT_TOLERANCE
        if far.any():
            warnings.warn(
                UnnormalisedWarning(
                    f"{source}: {name} rotation renormalised in {int(far.sum())} frames "
                    f"(norms {norms[far].min():.3f} to {norms[far].max():.3f}, first in frame "
                    f"{int(np.argmax(far))})"
                ),
                stacklevel=2,
            )
    loop = data.get("Loop")
    return table, loop is True or (isinstance(loop, str) and loop.lower() == "wrap")


def _frame_time(table: Array, source: str, starts: list[int]) -> float:
    """The clip's fixed frame duration [s]; the last frame's duration (often 0) is ignored."""
    dur = table[:-1, 0] if len(table) > 1 else table[:, 0]
    ft = float(np.median(dur))
    if not ft > 0:
        raise MotionError(f"frame durations must be positive, got {ft}", source)
    off = np.abs(dur - ft) > 1e-3 * ft
    if off.any():
        i = int(np.argmax(off))
        raise MotionError(
            f"frame {i} lasts {dur[i]} s, not {ft} s: only a fixed frame rate is supported",
            source,
            starts[i] if i < len(starts) else None,
        )
    return ft


def deepmimic_source(text: str, source: str = "<deepmimic>") -> tuple[SourceMotion, bool]:
    """Parse DeepMimic JSON text into a retargeting source (URDF axes, metres) and loop flag.

    Raises:
        MotionError: malformed JSON (with its line), a frame with the wrong
            number of values, a non-number or NaN, a non-unit quaternion.
    """
    table, loop = _parse(text, source)
    ft = _frame_time(table, source, _frame_lines(text))
    f = table.shape[0]
    rot = np.zeros((f, len(_JOINTS), 4))
    for k, (_, _, _, col, kind, _) in enumerate(_JOINTS):
        if kind == "q":
            q = table[:, col : col + 4]
            rot[:, k] = q / np.linalg.norm(q, axis=1, keepdims=True)
        else:
            rot[:, k] = qaxis("z", table[:, col])
    motion = SourceMotion(
        names=tuple(j[0] for j in _JOINTS),
        parents=tuple(j[1] for j in _JOINTS),
        offsets=URDF_SCALE * np.array([j[2] for j in _JOINTS]),
        tips=URDF_SCALE * np.array([_TIPS.get(j[0], (0.0, 0.0, 0.0)) for j in _JOINTS]),
        rotations=rot,
        root_positions=table[:, 1:4].copy(),
        frame_time=ft,
        source=source,
    )
    return motion, loop


def spread_rotation(clip: Clip, bones: tuple[str, ...]) -> Clip:
    """Share the rotation of bones[0] equally over the chain bones (parent to child).

    Each gets the fraction 1/len(bones) of it (slerp from identity), so the
    last bone's world orientation, and so every descendant's, is unchanged.
    bones[1:] must not be driven already in clip.
    """
    k = clip.bones.index(bones[0])
    part = qpow(clip.rotations[:, k], 1.0 / len(bones))
    names = list(clip.bones)
    rots = [clip.rotations[:, i] for i in range(len(names))]
    rots[k] = part
    for b in bones[1:]:
        names.append(b)
        rots.append(part)
    order = sorted(range(len(names)), key=lambda i: BONE_NAMES.index(names[i]))
    return Clip(
        tuple(names[i] for i in order),
        clip.root_positions,
        np.stack([rots[i] for i in order], axis=1),
        clip.frame_time,
        clip.loop,
        clip.source,
    )


def load_deepmimic(path: str | Path, skeleton: Skeleton | None = None) -> Clip:
    """Load a DeepMimic clip retargeted onto skeleton (default `default_skeleton()`).

    Raises:
        MotionError: the file cannot be read or is malformed (see `deepmimic_source`).
    """
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except UnicodeDecodeError as e:
        raise MotionError(f"not a text file ({e.reason} at byte {e.start})", str(p)) from None
    except OSError as e:
        raise MotionError(f"cannot read: {e.strerror or e}", str(p)) from None
    motion, loop = deepmimic_source(text, str(p))
    sk = skeleton or default_skeleton()
    clip = retarget(motion, sk, MAPPING, loop=loop, aligned=("leftFoot", "rightFoot"))
    return spread_rotation(clip, tuple(b for b in _SPINE if b in sk))
