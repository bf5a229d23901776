"""Points on a collider's surface, and the point inside it each one is seen from.

Used to measure how far a collider comes out of the skin (`protrusion`), on a
denser and differently placed set of rays than the fit (colliders.py) used. A
collider's frame is its bone's (joint at the origin).
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from pliant.shared.collider import Collider
from pliant.shared.vrm.raycast import first_hit

Array = npt.NDArray[np.float64]


def _basis(a: Array) -> tuple[Array, Array]:
    helper = np.array([1.0, 0.0, 0.0]) if abs(a[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    u = np.cross(a, helper)
    u /= np.linalg.norm(u)
    return u, np.cross(a, u)


def capsule_points(p0: Array, p1: Array, r: float, n: int = 12) -> tuple[Array, Array]:
    """(k, 3) surface points of a capsule and (k, 3) the axis points they are seen from."""
    axis = p1 - p0
    length = float(np.linalg.norm(axis))
    a = axis / length if length > 1e-9 else np.array([0.0, 0.0, 1.0])
    u, v = _basis(a)
    ang = np.linspace(0.0, 2 * np.pi, n, endpoint=False)
    ring = np.cos(ang)[:, None] * u + np.sin(ang)[:, None] * v  # (n, 3)
    pts: list[Array] = []
    src: list[Array] = []
    for t in np.linspace(0.0, 1.0, max(2, n // 2)):
        c = p0 + t * axis
        pts.append(c + r * ring)
        src.append(np.repeat(c[None], n, axis=0))
    for end, sign in ((p0, -1.0), (p1, 1.0)):
        for el in (np.pi / 4, np.pi / 2):  # half-way round the cap, then its pole
            d = np.cos(el) * ring + np.sin(el) * sign * a
            pts.append(end + r * (d if el < np.pi / 2 else d[:1]))
            src.append(np.repeat(end[None], len(pts[-1]), axis=0))
    return np.concatenate(pts), np.concatenate(src)


def box_points(centre: Array, half: Array, n: int = 4) -> tuple[Array, Array]:
    """(k, 3) surface points of an axis-aligned box (a grid on each face), seen from its centre."""
    g = np.linspace(-1.0, 1.0, n + 1)
    pts: list[Array] = []
    for axis in range(3):
        others = [i for i in range(3) if i != axis]
        for sign in (-1.0, 1.0):
            uu, vv = np.meshgrid(g, g)
            face = np.zeros((uu.size, 3))
            face[:, axis] = sign
            face[:, others[0]] = uu.ravel()
            face[:, others[1]] = vv.ravel()
            pts.append(face)
    unit = np.unique(np.concatenate(pts), axis=0)
    return centre + unit * half, np.repeat(centre[None], len(unit), axis=0)


def collider_points(col: Collider, dense: bool = False) -> tuple[Array, Array]:
    """Surface points of a collider and the inner points they are seen from (bone frame)."""
    if col.kind == "capsule" and col.fromto is not None:
        f = np.asarray(col.fromto)
        return capsule_points(f[:3], f[3:], col.size[0], 24 if dense else 12)
    if col.kind == "box":
        return box_points(np.asarray(col.pos), np.asarray(col.size), 8 if dense else 4)
    # a sphere: a capsule of no length
    c = np.asarray(col.pos)
    return capsule_points(c, c + np.array([0.0, 0.0, 1e-9]), col.size[0], 24 if dense else 12)


def protrusion(points: Array, seen_from: Array, triangles: Array) -> Array:
    """(k,) how far each surface point lies beyond the skin [m] (0 inside).

    Seen from its inner point, a surface point is outside when the ray towards it
    meets the skin first; it protrudes by how much further it lies.
    """
    ray = points - seen_from
    dist = np.linalg.norm(ray, axis=1)
    dirs = ray / np.maximum(dist, 1e-12)[:, None]
    hit = first_hit(seen_from, dirs, triangles)
    out: Array = np.where(np.isfinite(hit), np.maximum(dist - hit, 0.0), 0.0)
    return out
