"""Colliders fitted to a skinned mesh: per bone a capsule (a box for hands, feet, toes).

Rays from inside a bone to its skin size its collider (raycast.py):

- a capsule lies along the bone, from its joint to its tail (riggers put joints in
  the middle of a limb), or across the torso, left to right, centred between the
  skin in front and behind. At stations along that axis, rays go out around the
  axis and, for the caps, forwards and backwards at 45 and 0 degrees; of every span
  of stations, the capsule whose radius stays under the nearest skin less `MARGIN`
  and whose volume is largest is taken;
- a box is aligned with the bone's frame (the world's at rest), its half extents the
  skin's distance from its centre along each axis, then shrunk until its corners
  and edge middles lie inside too.

So the colliders stay inside the mesh's outline (the paper's colliders do), and
avatars touch where their skins touch; `surface.protrusion` checks that
independently, by winding numbers. A bone whose skin the rays do not find around
it gets the largest sphere at its joint that they allow.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import numpy.typing as npt

from pliant.shared.collider import MAX_SIZE, MIN_SIZE, Collider
from pliant.shared.skeleton import Skeleton
from pliant.shared.vrm.mesh import RestMesh
from pliant.shared.vrm.raycast import first_hit, near
from pliant.shared.vrm.surface import collider_points, protrusion

Array = npt.NDArray[np.float64]

MARGIN = 0.002  # [m] kept between a collider and the skin
MIN_VERTICES = 12
BOX_BONES = ("Hand", "Foot", "Toes")
TORSO = ("hips", "spine", "chest", "upperChest")
_REACH = 0.3  # [m] how far around its own vertices a bone looks for skin
_STATIONS = 15
_AROUND = 16


def _basis(a: Array) -> tuple[Array, Array]:
    helper = np.array([1.0, 0.0, 0.0]) if abs(a[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    u = np.cross(a, helper)
    u /= np.linalg.norm(u)
    return u, np.cross(a, u)


def _r3(v: Array) -> tuple[float, float, float]:
    return (round(float(v[0]), 6), round(float(v[1]), 6), round(float(v[2]), 6))


def _capsule_between(name: str, p0: Array, p1: Array, tris: Array) -> Collider | None:
    """The largest capsule inside the skin along the segment p0-p1 (stations on it)."""
    axis = p1 - p0
    length = float(np.linalg.norm(axis))
    if length < 1e-4:
        return None
    a = axis / length
    u, v = _basis(a)
    ang = np.linspace(0.0, 2 * np.pi, _AROUND, endpoint=False)
    ring = np.cos(ang)[:, None] * u + np.sin(ang)[:, None] * v
    s45 = np.sqrt(0.5)
    fwd = np.concatenate([s45 * ring + s45 * a, a[None]])  # the far cap's directions
    back = np.concatenate([s45 * ring - s45 * a, -a[None]])
    ts = np.linspace(0.0, length, _STATIONS)
    centres = p0 + ts[:, None] * a
    dirs = np.concatenate([ring, fwd, back])
    k = len(dirs)
    hits = first_hit(np.repeat(centres, k, axis=0), np.tile(dirs, (_STATIONS, 1)), tris)
    hits = hits.reshape(_STATIONS, k) - MARGIN
    side = hits[:, :_AROUND].min(axis=1)  # (stations,)
    cap_f = hits[:, _AROUND : _AROUND + len(fwd)].min(axis=1)
    cap_b = hits[:, _AROUND + len(fwd) :].min(axis=1)
    best: tuple[float, int, int, float] | None = None
    for i in range(_STATIONS):
        for j in range(i, _STATIONS):
            r = min(float(side[i : j + 1].min()), float(cap_b[i]), float(cap_f[j]), MAX_SIZE)
            if not (np.isfinite(r) and r >= MIN_SIZE):
                continue
            vol = np.pi * r * r * (ts[j] - ts[i]) + 4.0 / 3.0 * np.pi * r**3
            if best is None or vol > best[0]:
                best = (vol, i, j, r)
    if best is None:
        return None
    _, i, j, r = best
    q0, q1 = centres[i], centres[j] if j > i else centres[i] + 1e-4 * a
    return Collider(name, "capsule", (round(r, 6), 0.0, 0.0), fromto=(*_r3(q0), *_r3(q1)))


def _capsule(name: str, tail: Array, tris: Array) -> Collider | None:
    if name not in TORSO:
        return _capsule_between(name, np.zeros(3), tail, tris)
    x, y = np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0])
    centre = 0.5 * tail
    front_back = first_hit(np.array([centre, centre]), np.array([x, -x]), tris)
    if np.isfinite(front_back).all():
        centre = centre + 0.5 * (front_back[0] - front_back[1]) * x
    sides = first_hit(np.array([centre, centre]), np.array([y, -y]), tris)
    if not np.isfinite(sides).all():
        return None
    return _capsule_between(name, centre - sides[1] * y, centre + sides[0] * y, tris)


_CORNERS = np.array(
    [
        [i, j, k]
        for i in (-1, 0, 1)
        for j in (-1, 0, 1)
        for k in (-1, 0, 1)
        if (i, j, k) != (0, 0, 0)
    ],
    dtype=np.float64,
)


def _box(name: str, centre: Array, tris: Array) -> Collider | None:
    eye = np.eye(3)
    faces = first_hit(np.repeat(centre[None], 6, axis=0), np.concatenate([eye, -eye]), tris)
    if not np.isfinite(faces).all():
        return None
    half = np.minimum(faces[:3], faces[3:]) - MARGIN
    if half.min() < MIN_SIZE:
        return None
    pts = _CORNERS * half
    dist = np.linalg.norm(pts, axis=1)
    d = first_hit(np.repeat(centre[None], len(pts), axis=0), pts / dist[:, None], tris)
    scale = min(1.0, float(np.min((d - MARGIN) / dist)))
    size = np.minimum(half * scale, MAX_SIZE)
    if size.min() < MIN_SIZE:
        return None
    return Collider(name, "box", _r3(size), pos=_r3(centre))


def _sphere(name: str, tris: Array) -> Collider:
    """The largest sphere at the joint that the rays allow (the smallest allowed if none)."""
    g = _CORNERS / np.linalg.norm(_CORNERS, axis=1)[:, None]
    d = first_hit(np.zeros((len(g), 3)), g, tris) - MARGIN
    r = float(np.clip(d.min(), MIN_SIZE, MAX_SIZE)) if np.isfinite(d).all() else MIN_SIZE
    return Collider(name, "sphere", (round(r, 6), 0.0, 0.0), pos=(0.0, 0.0, 0.0))


def fit_colliders(skeleton: Skeleton, mesh: RestMesh) -> dict[str, Collider]:
    """A collider for every bone, fitted to the skin, in each bone's frame [m]."""
    rest = skeleton.rest_positions()
    tri_all = mesh.vertices[mesh.triangles]  # (m, 3, 3)
    out: dict[str, Collider] = {}
    for bone in skeleton.bones:
        origin = rest[bone.name]
        verts = mesh.of(bone.name)
        region = np.concatenate([verts, origin[None]])
        tris = near(tri_all, region.min(axis=0) - _REACH, region.max(axis=0) + _REACH) - origin
        tail = np.asarray(bone.tail, dtype=np.float64)
        col: Collider | None = None
        if len(verts) >= MIN_VERTICES and bone.name.endswith(BOX_BONES):
            lo, hi = np.quantile(verts - origin, [0.02, 0.98], axis=0)
            for centre in (0.5 * (lo + hi), 0.35 * tail, 0.5 * tail):
                col = col or _box(bone.name, centre, tris)
        elif len(verts) >= MIN_VERTICES:
            col = _capsule(bone.name, tail, tris)
        out[bone.name] = _settled(col if col is not None else _sphere(bone.name, tris), tris)
    return out


def _settled(col: Collider, tris: Array) -> Collider:
    """The collider shrunk until the rays to its surface points (surface.py) meet no skin
    before them: a crease between the fit's stations can come closer than they saw."""
    for _ in range(4):
        pts, src = collider_points(col)
        worst = float(protrusion(pts, src, tris).max())
        if worst <= 0.0:
            break
        cut = worst + 0.5e-3
        size = tuple(max(x - cut, MIN_SIZE) if x > 0 else 0.0 for x in col.size)
        col = dataclasses.replace(col, size=_r3(np.asarray(size)))
    return col
