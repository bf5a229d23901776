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
        q = np.array(
            [0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s]
        )
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = 2.0 * np.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
        q = np.array(
            [(m[2, 1] - m[1, 2]) / s, 0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s]
        )
    elif m[1, 1] > m[2, 2]:
        s = 2.0 * np.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2])
        q = np.array(
            [(m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s]
        )
    else:
        s = 2.0 * np.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1])
        q = np.array(
            [(m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s]
        )
    q = q / np.linalg.norm(q)
    out: Array = q if q[0] >= 0 else -q
    return out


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


def quats_to_mats(q: Array) -> Array:
    """(B, 3, 3) rotation matrices of (B, 4) unit quaternions."""
    w, x, y, z = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    out = np.empty((q.shape[0], 3, 3))
    out[:, 0, 0] = 1 - 2 * (y * y + z * z)
    out[:, 0, 1] = 2 * (x * y - w * z)
    out[:, 0, 2] = 2 * (x * z + w * y)
    out[:, 1, 0] = 2 * (x * y + w * z)
    out[:, 1, 1] = 1 - 2 * (x * x + z * z)
    out[:, 1, 2] = 2 * (y * z - w * x)
    out[:, 2, 0] = 2 * (x * z - w * y)
    out[:, 2, 1] = 2 * (y * z + w * x)
    out[:, 2, 2] = 1 - 2 * (x * x + y * y)
    return out


def _wrap(x: Array) -> Array:
    out: Array = (x + np.pi) % (2 * np.pi) - np.pi
    return out


def _alternate(angles: Array) -> Array:
    """The other Euler branch (bones, 2 or 3): (a + pi, pi - b[, c + pi])."""
    out = angles + np.pi
    out[:, 1] = np.pi - angles[:, 1]
    return out


def _excess(x: Array, lo: Array, hi: Array) -> Array:
    """How far [rad] each angle lies outside its range (0 inside)."""
    out: Array = np.maximum(np.maximum(lo - x, x - hi), 0.0)
    return out


def _nearest_in_range(x: Array, lo: Array, hi: Array) -> Array:
    """Each angle's representative among x, x +- 2 pi that lies nearest its range [lo, hi]."""
    cands = np.stack([x, x - 2 * np.pi, x + 2 * np.pi])  # (3, ...)
    ex = np.stack([_excess(c, lo, hi) for c in cands])
    pick = np.argmin(ex, axis=0)  # the first (x itself) on a tie
    out: Array = np.take_along_axis(cands, pick[None], axis=0)[0]
    return out


class EulerBatch:
    """euler_from_quat for many bones at once, each with its own axes (vectorised).

    Args:
        axes: per bone, the axes string as for euler_from_quat.
    The output of `__call__` concatenates every bone's angles in order.
    """

    def __init__(self, axes: list[str]) -> None:
        self.axes = axes
        rows_i, rows_j, rows_k, sign, pick, bone_of = [], [], [], [], [], []
        twist_bones, twist_comp, twist_pos, triples, pairs = [], [], [], [], []
        pos = 0
        for b, ax in enumerate(axes):
            euler_from_quat(ax, IDENTITY)  # validates
            if len(ax) == 3:
                triples.append(pos)
            if len(ax) == 2:
                pairs.append(pos)
            if len(ax) == 1:
                twist_bones.append(b)
                twist_comp.append(1 + _AXIS_INDEX[ax])
                twist_pos.append(pos)
                pos += 1
                continue
            full = ax if len(ax) == 3 else ax + (set("xyz") - set(ax)).pop()
            i, j, k = (_AXIS_INDEX[a] for a in full)
            e = 1.0 if (i, j, k) in ((0, 1, 2), (1, 2, 0), (2, 0, 1)) else -1.0
            for n in range(len(ax)):
                rows_i.append(i)
                rows_j.append(j)
                rows_k.append(k)
                sign.append(e)
                pick.append((n, pos))
                bone_of.append(b)
                pos += 1
        self.size = pos
        self._triples = np.array(triples, dtype=np.int64)  # first output index of 3-angle bones
        self._pairs = np.array(pairs, dtype=np.int64)  # and of 2-angle bones
        self._i, self._j, self._k = np.array(rows_i), np.array(rows_j), np.array(rows_k)
        self._e = np.array(sign)
        self._which = np.array([p[0] for p in pick])
        self._pos = np.array([p[1] for p in pick], dtype=np.int64)
        self._bone = np.array(bone_of, dtype=np.int64)
        self._tb = np.array(twist_bones, dtype=np.int64)
        self._tc = np.array(twist_comp, dtype=np.int64)
        self._tp = np.array(twist_pos, dtype=np.int64)

    def closest(self, angles: Array, near: Array, unwrap: Array | None = None) -> Array:
        """Pick, per bone of two or three angles, the Euler branch closest to `near`.

        A rotation has two Tait-Bryan decompositions, (a, b, c) and
        (a + pi, pi - b, c + pi); following a motion means staying on one. A
        two-angle bone (its third angle dropped) has the same two, less c: both
        keep the direction of the dropped axis (the bone's twist axis).
        Angles come back in [-pi, pi], except where `unwrap` (bool, size,)
        is set: those continue from `near` without a jump.
        """
        out = angles.copy()
        for rows in self._branch_rows():
            cur = angles[rows]
            alt = _alternate(cur)
            ref = near[rows]
            d_cur = np.abs(_wrap(cur - ref)).sum(axis=1)
            d_alt = np.abs(_wrap(alt - ref)).sum(axis=1)
            use = d_alt < d_cur
            out[rows[use]] = alt[use]
        result: Array = _wrap(out)
        if unwrap is not None:
            result[unwrap] = near[unwrap] + _wrap(out[unwrap] - near[unwrap])
        return result

    def _branch_rows(self) -> list[npt.NDArray[np.int64]]:
        """Output indices (bones, 3) of the three-angle bones and (bones, 2) of the two-angle."""
        t, p = self._triples, self._pairs
        return [
            r for r in (np.stack([t, t + 1, t + 2], axis=1), np.stack([p, p + 1], axis=1)) if r.size
        ]

    def least_violation(self, angles: Array, lo: Array, hi: Array) -> Array:
        """The decomposition that lies nearest to the ranges [lo, hi] (size,) [rad].

        Each angle takes its 2 pi representative nearest its range; each bone
        of two or three angles the Euler branch whose angles then lie outside
        their ranges by the least in total (the current one on a tie).
        Infinite bounds (the root) leave angles in [-pi, pi].
        """
        out = _nearest_in_range(angles, lo, hi)
        for rows in self._branch_rows():
            cur = out[rows]
            alt = _nearest_in_range(_wrap(_alternate(angles[rows])), lo[rows], hi[rows])
            worse = _excess(cur, lo[rows], hi[rows]).sum(axis=1)
            use = _excess(alt, lo[rows], hi[rows]).sum(axis=1) < worse
            out[rows[use]] = alt[use]
        return out

    def __call__(self, quats: Array) -> Array:
        """quats (B, 4) -> angles (size,) [rad]."""
        out = np.empty(self.size)
        if self._bone.size:
            r = quats_to_mats(quats[self._bone])
            n = np.arange(self._bone.size)
            e = self._e
            a = np.arctan2(-e * r[n, self._j, self._k], r[n, self._k, self._k])
            b = np.arcsin(np.clip(e * r[n, self._i, self._k], -1.0, 1.0))
            c = np.arctan2(-e * r[n, self._i, self._j], r[n, self._i, self._i])
            out[self._pos] = np.choose(self._which, [a, b, c])
        if self._tb.size:
            q = quats[self._tb]
            ang = 2.0 * np.arctan2(q[np.arange(self._tb.size), self._tc], q[:, 0])
            out[self._tp] = (ang + np.pi) % (2 * np.pi) - np.pi
        return out
