"""Quaternion helpers over stacks of quaternions, for whole clips at once.

Quaternions are (w, x, y, z) in the last axis, shape (..., 4); vectors (..., 3).
These broadcast like numpy arithmetic; `pliant.shared.rotations` has the
single-quaternion versions with the same conventions. Angles in radians.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

Array = npt.NDArray[np.float64]

_AXES = {"x": 0, "y": 1, "z": 2}


def qmul(a: Array, b: Array) -> Array:
    """Hamilton product a * b, (..., 4) x (..., 4) -> (..., 4): apply b first, then a."""
    aw, ax, ay, az = np.moveaxis(np.asarray(a, dtype=np.float64), -1, 0)
    bw, bx, by, bz = np.moveaxis(np.asarray(b, dtype=np.float64), -1, 0)
    out = np.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        axis=-1,
    )
    return out


def qconj(q: Array) -> Array:
    """Conjugate (the inverse of a unit quaternion), (..., 4)."""
    out: Array = np.asarray(q, dtype=np.float64) * np.array([1.0, -1.0, -1.0, -1.0])
    return out


def qnormalize(q: Array) -> Array:
    """Unit quaternions (..., 4) with w >= 0 (the same rotations)."""
    q = np.asarray(q, dtype=np.float64)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    out: Array = np.where(q[..., :1] < 0.0, -q, q)
    return out


def qrot(q: Array, v: Array) -> Array:
    """Rotate vectors v (..., 3) by unit quaternions q (..., 4) -> (..., 3)."""
    q = np.asarray(q, dtype=np.float64)
    v = np.asarray(v, dtype=np.float64)
    w = q[..., :1]
    u = q[..., 1:]
    t = 2.0 * np.cross(u, v)
    out: Array = v + w * t + np.cross(u, t)
    return out


def qaxis(axis: str, angle: Array) -> Array:
    """Rotations by angle (...,) [rad] about the coordinate axis "x", "y" or "z" -> (..., 4)."""
    angle = np.asarray(angle, dtype=np.float64)
    out = np.zeros((*angle.shape, 4))
    out[..., 0] = np.cos(0.5 * angle)
    out[..., 1 + _AXES[axis]] = np.sin(0.5 * angle)
    return out


def qfrom_euler(axes: str, angles: Array) -> Array:
    """Intrinsic Euler composition R(axes[0]) R(axes[1]) ..., angles (..., len(axes)) [rad].

    Matches `pliant.shared.rotations.quat_from_euler`. Result (..., 4).
    """
    angles = np.asarray(angles, dtype=np.float64)
    q = np.zeros((*angles.shape[:-1], 4))
    q[..., 0] = 1.0
    for k, ax in enumerate(axes):
        q = qmul(q, qaxis(ax, angles[..., k]))
    return q


def qpow(q: Array, u: float) -> Array:
    """Fraction u of each rotation along the shortest path from identity, (..., 4).

    slerp(identity, q, u): qpow(q, 0.5) applied twice gives q (up to sign).
    """
    q = qnormalize(q)
    w = np.clip(q[..., 0], -1.0, 1.0)
    half = np.arccos(w)
    s = np.sin(half)
    small = s < 1e-9
    scale = np.where(small, u, np.sin(u * half) / np.where(small, 1.0, s))
    out = np.empty_like(q)
    out[..., 0] = np.cos(u * half)
    out[..., 1:] = q[..., 1:] * scale[..., None]
    return qnormalize(out)


def qbetween(a: Array, b: Array) -> Array:
    """The smallest rotation (4,) taking direction a (3,) onto direction b (3,).

    Neither needs unit length; either being zero gives identity. Opposite
    directions turn by pi about an axis perpendicular to a.
    """
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    na, nb = float(np.linalg.norm(a)), float(np.linalg.norm(b))
    if na < 1e-12 or nb < 1e-12:
        return np.array([1.0, 0.0, 0.0, 0.0])
    a, b = a / na, b / nb
    d = float(np.dot(a, b))
    if d < -1.0 + 1e-9:
        helper = np.array([1.0, 0.0, 0.0]) if abs(a[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
        axis = np.cross(a, helper)
        return np.concatenate([[0.0], axis / np.linalg.norm(axis)])
    q = np.concatenate([[1.0 + d], np.cross(a, b)])
    return qnormalize(q)
