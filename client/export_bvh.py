"""A recorded avatar's simulated motion as a BVH file (HIERARCHY / MOTION, as Blender reads).

The hierarchy is the avatar's skeleton (its description in the recording): one JOINT per
bone, OFFSET the bone's rest offset, an End Site at each leaf's tail. The root has
`Xposition Yposition Zposition Zrotation Xrotation Yrotation`, every other joint
`Zrotation Xrotation Yrotation` (R = Rz Rx Ry, degrees). Lengths are centimetres and the
axes Y-up (BVH's usual frame): BVH (X, Y, Z) = Pliant (Y, Z, X), a proper rotation, so the
avatar faces +Z. Rest (all channels 0) is the T pose: Pliant's bone frames are
world-aligned at rest, so each joint's rotation is its parent's world rotation inverted
times its own.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import numpy.typing as npt

from pliant.client.motion.quat_batch import qconj, qmul, qnormalize
from pliant.shared.avatar import AvatarDescription
from pliant.shared.errors import PliantError
from pliant.shared.recording import PlayerInfo, Recording, RecordingError, parse_recording
from pliant.shared.rotations import quats_to_mats

Array = npt.NDArray[np.float64]

CM = 100.0  # BVH length unit per metre
#: Pliant axes -> BVH axes: bvh = AXES @ pliant (x -> Z, y -> X, z -> Y).
AXES = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])
ROT_CHANNELS = ("Zrotation", "Xrotation", "Yrotation")
POS_CHANNELS = ("Xposition", "Yposition", "Zposition")


def to_bvh_axes(q: Array) -> Array:
    """Quaternions (..., 4) of Pliant's frame expressed in BVH's: the axis rotated by AXES."""
    out = np.empty_like(q)
    out[..., 0] = q[..., 0]
    out[..., 1:] = q[..., 1:] @ AXES.T
    return out


def from_bvh_axes(q: Array) -> Array:
    """Inverse of `to_bvh_axes`."""
    out = np.empty_like(q)
    out[..., 0] = q[..., 0]
    out[..., 1:] = q[..., 1:] @ AXES
    return out


def euler_zxy(q: Array) -> Array:
    """(..., 3) intrinsic Z, X, Y angles [rad] of unit quaternions (..., 4): R = Rz Rx Ry."""
    shape = q.shape[:-1]
    r = quats_to_mats(q.reshape(-1, 4))
    z = np.arctan2(-r[:, 0, 1], r[:, 1, 1])
    x = np.arcsin(np.clip(r[:, 2, 1], -1.0, 1.0))
    y = np.arctan2(-r[:, 2, 0], r[:, 2, 2])
    return np.stack([z, x, y], axis=-1).reshape(*shape, 3)


def player_track(rec: Recording, info: PlayerInfo) -> tuple[Array, Array, Array]:
    """The frames in which the player's avatar is in the room: times (F,) [s], world body
    positions (F, nb, 3) [m] and quaternions (F, nb, 4), bodies in `info.bodies` order."""
    frames = [f for f in rec.frames if info.player_id in f.bodies]
    if not frames:
        raise RecordingError(f"player {info.name!r} has no frames in this recording")
    times = np.array([f.time for f in frames])
    pos = np.stack([f.bodies[info.player_id][0] for f in frames])
    quat = qnormalize(np.stack([f.bodies[info.player_id][1] for f in frames]))
    return times, pos, quat


def local_rotations(info: PlayerInfo, world: Array) -> Array:
    """(F, nb, 4) each body's rotation relative to its parent (the root's: world)."""
    skel = AvatarDescription.from_dict(info.avatar).skeleton
    index = {name: i for i, name in enumerate(info.bodies)}
    out = world.copy()
    for name, i in index.items():
        parent = skel.bone(name).parent
        if parent is not None:
            out[:, i] = qmul(qconj(world[:, index[parent]]), world[:, i])
    return out


def _fmt(v: Array) -> str:
    return " ".join(f"{x:.6f}" for x in v)


def bvh_text(rec: Recording, who: str) -> str:
    """The BVH of player `who` (name or id) of a recording."""
    info = rec.player(who)
    skel = AvatarDescription.from_dict(info.avatar).skeleton
    missing = set(skel.names) - set(info.bodies)
    if missing:
        raise RecordingError(f"the recording lacks bodies {sorted(missing)} of {info.name!r}")
    times, pos, quat = player_track(rec, info)
    local = to_bvh_axes(local_rotations(info, quat))
    angles = np.degrees(np.unwrap(euler_zxy(local), axis=0))  # (F, nb, 3), continuous
    root_pos = pos[:, info.bodies.index(skel.bones[0].name)] @ AXES.T * CM  # (F, 3)
    children: dict[str, list[str]] = {b.name: [] for b in skel.bones}
    for b in skel.bones[1:]:
        assert b.parent is not None
        children[b.parent].append(b.name)

    lines = ["HIERARCHY"]
    order: list[str] = []

    def joint(name: str, depth: int) -> None:
        bone = skel.bone(name)
        pad = "  " * depth
        root = bone.parent is None
        lines.append(f"{pad}{'ROOT' if root else 'JOINT'} {name}")
        lines.append(f"{pad}{{")
        offset = np.zeros(3) if root else AXES @ np.asarray(bone.offset) * CM
        lines.append(f"{pad}  OFFSET {_fmt(offset)}")
        chans = (*POS_CHANNELS, *ROT_CHANNELS) if root else ROT_CHANNELS
        lines.append(f"{pad}  CHANNELS {len(chans)} {' '.join(chans)}")
        order.append(name)
        for child in children[name]:
            joint(child, depth + 1)
        if not children[name]:
            lines.append(f"{pad}  End Site")
            lines.append(f"{pad}  {{")
            lines.append(f"{pad}    OFFSET {_fmt(AXES @ np.asarray(bone.tail) * CM)}")
            lines.append(f"{pad}  }}")
        lines.append(f"{pad}}}")

    joint(skel.bones[0].name, 0)
    dt = float(np.median(np.diff(times))) if len(times) > 1 else 1.0 / rec.meta["snapshot_rate"]
    lines += ["MOTION", f"Frames: {len(times)}", f"Frame Time: {dt:.6f}"]
    cols = [info.bodies.index(n) for n in order]
    for k in range(len(times)):
        row = [root_pos[k]] + [angles[k, c] for c in cols]
        lines.append(_fmt(np.concatenate(row)))
    return "\n".join(lines) + "\n"


def export_bvh(recording: Path, who: str, out: Path) -> tuple[int, list[str]]:
    """Write player `who`'s motion from the file `recording` to `out`; -> (frames, warnings
    about torn or corrupt chunks that were skipped)."""
    try:
        data = recording.read_bytes()
    except OSError as e:
        raise PliantError(f"cannot read {recording}: {e.strerror}") from None
    rec = parse_recording(data, str(recording))
    text = bvh_text(rec, who)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(text)
    return _frames(text), rec.warnings


def _frames(text: str) -> int:
    head = text[text.index("Frames:") :].split("\n", 1)[0]
    return int(head.split()[1])
