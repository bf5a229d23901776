"""Rays against triangles: how far the skin is from a point, in a direction.

`first_hit(origins, directions, triangles)` gives, per ray, the distance to the first
triangle it crosses, either side facing (inf where it crosses none). The test is
Moller and Trumbore's, rearranged so that every ray-triangle product is one matrix
product: a triangle's plane and the dual basis of its edges are computed once.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

Array = npt.NDArray[np.float64]

_EPS = 1e-12
_CHUNK = 4_000_000  # ray-triangle pairs per pass


def first_hit(origins: Array, directions: Array, triangles: Array) -> Array:
    """(r,) distance [m] along each unit direction to the nearest triangle; inf if none.

    origins, directions: (r, 3); triangles: (t, 3, 3) corner positions.
    """
    r = len(origins)
    out = np.full(r, np.inf)
    if r == 0 or len(triangles) == 0:
        return out
    v0 = triangles[:, 0]
    e1 = triangles[:, 1] - v0  # (t, 3)
    e2 = triangles[:, 2] - v0
    n = np.cross(e1, e2)
    nn = np.einsum("tj,tj->t", n, n)
    keep = nn > _EPS * _EPS
    v0, e1, e2, n, nn = v0[keep], e1[keep], e2[keep], n[keep], nn[keep]
    if len(n) == 0:
        return out
    au = np.cross(e2, n) / nn[:, None]  # q - v0 = u e1 + v e2  =>  u = (q - v0) . au
    av = np.cross(n, e1) / nn[:, None]
    cn = np.einsum("tj,tj->t", v0, n)
    cu = np.einsum("tj,tj->t", v0, au)
    cv = np.einsum("tj,tj->t", v0, av)
    step = max(1, _CHUNK // len(n))
    for lo in range(0, r, step):
        o = origins[lo : lo + step]
        d = directions[lo : lo + step]
        den = d @ n.T  # (k, t)
        ok = np.abs(den) > _EPS
        t = np.divide(cn - o @ n.T, den, out=np.full_like(den, -1.0), where=ok)
        u = o @ au.T + t * (d @ au.T) - cu
        v = o @ av.T + t * (d @ av.T) - cv
        hit = (t > 0) & (u >= 0) & (v >= 0) & (u + v <= 1)
        out[lo : lo + step] = np.where(hit, t, np.inf).min(axis=1)
    return out


def near(triangles: Array, lo: Array, hi: Array) -> Array:
    """(k, 3, 3) the triangles whose bounding box meets the box [lo, hi] (a broad phase)."""
    tmin, tmax = triangles.min(axis=1), triangles.max(axis=1)
    keep = np.all((tmax >= lo) & (tmin <= hi), axis=1)
    out: Array = triangles[keep]
    return out
