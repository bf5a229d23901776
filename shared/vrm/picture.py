"""A picture of an avatar's colliders over its skin, from the front and from the side.

The colliders are drawn as the built MuJoCo model places them at rest (fitted or
rule colliders alike), each as its outline in that view; the skin as its triangles.
"""

from __future__ import annotations

from pathlib import Path

import mujoco
import numpy as np
import numpy.typing as npt

from pliant.shared.avatar import AvatarModel
from pliant.shared.vrm.mesh import RestMesh

Array = npt.NDArray[np.float64]

#: (horizontal, vertical) world axes of each view: front (the avatar's left on the
#: right, as seen facing it) and its right side (forward to the right).
VIEWS = {"front": (1, 2), "side": (0, 2)}


def _stadium(a: Array, b: Array, r: float, n: int = 16) -> Array:
    """(k, 2) outline of a 2-D capsule from a to b of radius r."""
    d = b - a
    length = float(np.linalg.norm(d))
    u = d / length if length > 1e-9 else np.array([0.0, 1.0])
    nrm = np.array([-u[1], u[0]])
    ang = np.linspace(-np.pi / 2, np.pi / 2, n)
    cap_b = b + r * (np.cos(ang)[:, None] * u + np.sin(ang)[:, None] * nrm)
    cap_a = a + r * (-np.cos(ang)[:, None] * u - np.sin(ang)[:, None] * nrm)
    return np.concatenate([cap_b, cap_a])


def outlines(avatar: AvatarModel, axes: tuple[int, int]) -> list[Array]:
    """Each collider's outline in the plane of two world axes, at rest [m]."""
    model, data = avatar.compile()
    mujoco.mj_forward(model, data)
    ax = list(axes)
    out: list[Array] = []
    for g in range(model.ngeom):
        pos, mat, size = data.geom_xpos[g], data.geom_xmat[g].reshape(3, 3), model.geom_size[g]
        kind = model.geom_type[g]
        if kind == mujoco.mjtGeom.mjGEOM_CAPSULE:
            half = mat[:, 2] * size[1]
            out.append(_stadium((pos - half)[ax], (pos + half)[ax], float(size[0])))
        elif kind == mujoco.mjtGeom.mjGEOM_SPHERE:
            out.append(_stadium(pos[ax], pos[ax], float(size[0])))
        elif kind == mujoco.mjtGeom.mjGEOM_BOX:
            corners = np.array(
                [[i, j, k] for i in (-1, 1) for j in (-1, 1) for k in (-1, 1)], dtype=np.float64
            )
            pts = (pos + (corners * size) @ mat.T)[:, ax]
            lo, hi = pts.min(axis=0), pts.max(axis=0)
            out.append(np.array([[lo[0], lo[1]], [hi[0], lo[1]], [hi[0], hi[1]], [lo[0], hi[1]]]))
    return out


def draw(avatar: AvatarModel, mesh: RestMesh | None, path: Path, title: str) -> Path:
    """Write the picture (PNG) to path."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.collections import PolyCollection

    fig, axs = plt.subplots(1, 2, figsize=(9, 6))
    for ax, (view, axes) in zip(axs, VIEWS.items(), strict=True):
        if mesh is not None:
            tri = mesh.vertices[mesh.triangles][:, :, list(axes)]
            ax.add_collection(
                PolyCollection(list(tri), facecolors="0.85", edgecolors="0.6", linewidths=0.2)
            )
        shapes = outlines(avatar, axes)
        ax.add_collection(
            PolyCollection(shapes, facecolors=(0.85, 0.3, 0.2, 0.35), edgecolors=(0.6, 0.1, 0.0))
        )
        every = np.concatenate(shapes + ([] if mesh is None else [mesh.vertices[:, list(axes)]]))
        lo, hi = every.min(axis=0) - 0.05, every.max(axis=0) + 0.05
        ax.set_xlim(lo[0], hi[0])
        ax.set_ylim(lo[1], hi[1])
        ax.set_aspect("equal")
        ax.set_title(f"{view} ({'left' if view == 'front' else 'forward'} to the right)")
        ax.set_xlabel("y [m]" if view == "front" else "x [m]")
        ax.set_ylabel("z [m]")
    fig.suptitle(title)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path
