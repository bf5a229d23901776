"""Quaternion and Euler-angle helpers. Quaternions are (w, x, y, z), unit length.

Pure functions over numpy arrays; angles in radians.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

Array = npt.NDArray[np.float64]

_AXIS_INDEX = {"x": 0, "y": 1, "z": 2}
IDENTITY: Array = np.array([1.0, 0.0, 0.0, 0.0])


def quat_mul(a: Array, b: Array) -> Array:
    """Hamilton product a * b (apply b first, then a)."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return np.array(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ]
    )


def quat_conj(q: Array) -> Array:
    return np.array([q[0], -q[1], -q[2], -q[3]])


def quat_normalize(q: Array) -> Array:
    n = float(np.linalg.norm(q))
    if not np.isfinite(n) or n < 1e-12:
        raise ValueError(f"quaternion {q!r} has no direction")
    out: Array = np.asarray(q, dtype=np.float64) / n
    return out


def quat_from_axis_angle(axis: Array | tuple[float, float, float], angle: float) -> Array:
    a = np.asarray(axis, dtype=np.float64)
    a = a / np.linalg.norm(a)
    h = 0.5 * angle
    return np.concatenate([[np.cos(h)], np.sin(h) * a])


def quat_to_mat(q: Array) -> Array:
    """(3, 3) rotation matrix of a unit quaternion."""
    w, x, y, z = q
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def mat_to_quat(m: Array) -> Array:
    """Unit quaternion (w >= 0) of a (3, 3) rotation matrix."""
    tr = m[0, 0] + m[1, 1] + m[2, 2]
    if tr > 0:
        s = 2.0 * np.sqrt(tr + 1.0)
        q = np.array([0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s])
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = 2.0 * np.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
        q = np.array([(m[2, 1] - m[1, 2]) / s, 0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s])
    elif m[1, 1] > m[2, 2]:
        s = 2.0 * np.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2])
        q = np.array([(m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s])
    else:
        s = 2.0 * np.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1])
        q = np.array([(m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s])
    q = q / np.linalg.norm(q)
    return q if q[0] >= 0 else -q


def quat_rotate(q: Array, v: Array) -> Array:
    """Rotate vector v (3,) by q."""
    out: Array = quat_to_mat(q) @ np.asarray(v, dtype=np.float64)
    return out


def quat_from_euler(axes: str, angles: Array | list[float] | tuple[float, ...]) -> Array:
    """Intrinsic composition R = R(axes[0], angles[0]) R(axes[1], angles[1]) ..."""
    q = IDENTITY.copy()
    for ax, ang in zip(axes, angles, strict=True):
        e = np.zeros(3)
        e[_AXIS_INDEX[ax]] = 1.0
        q = quat_mul(q, quat_from_axis_angle(e, float(ang)))
    return q


def euler_from_quat(axes: str, q: Array) -> Array:
    """Angles (len(axes),) with quat_from_euler(axes, angles) closest to q.

    axes: one to three distinct letters of "xyz". Three letters give the exact
    intrinsic Tait-Bryan decomposition. Two letters decompose with the
    missing axis appended last and drop its angle. One letter gives the twist
    about that axis (swing-twist decomposition).
    """
    if len(set(axes)) != len(axes) or not 1 <= len(axes) <= 3 or set(axes) - set("xyz"):
        raise ValueError(f"axes must be 1 to 3 distinct letters of 'xyz', got {axes!r}")
    if len(axes) == 1:
        k = _AXIS_INDEX[axes]
        w, v = q[0], q[1 + k]
        ang = 2.0 * np.arctan2(v, w)
        return np.array([(ang + np.pi) % (2 * np.pi) - np.pi])
    full = axes if len(axes) == 3 else axes + (set("xyz") - set(axes)).pop()
    i, j, k = (_AXIS_INDEX[a] for a in full)
    e = 1.0 if (i, j, k) in ((0, 1, 2), (1, 2, 0), (2, 0, 1)) else -1.0
    r = quat_to_mat(q)
    b = np.arcsin(np.clip(e * r[i, k], -1.0, 1.0))
    a = np.arctan2(-e * r[j, k], r[k, k])
    c = np.arctan2(-e * r[i, j], r[i, i])
    return np.array([a, b, c])[: len(axes)]
