"""Offscreen pictures of recorded poses, for the benchmarks' reports (`contact`, `motion`).

Offscreen rendering needs MUJOCO_GL=osmesa (or egl) set before mujoco is imported;
`pliant` sets it when there is no display. Where no GL context can be made the pictures
are left out and the benchmark still writes its figures.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterable
from typing import Any

import mujoco
import numpy as np
import numpy.typing as npt

Array = npt.NDArray[np.float64]
#: Puts one recorded frame into the data (its qpos, or part of it).
Place = Callable[[mujoco.MjData, Array], None]
#: Aims the camera at the posed data (after mj_forward: body positions are current).
Aim = Callable[[mujoco.MjData, mujoco.MjvCamera], None]


def images(
    model: mujoco.MjModel,
    frames: Iterable[Array],
    size: tuple[int, int],
    camera: mujoco.MjvCamera,
    place: Place,
    aim: Aim | None = None,
) -> list[Any]:
    """RGB images (H, W, 3) of size (H, W), one per frame seen from `camera`;
    [] when no GL context can be made."""
    if not os.environ.get("MUJOCO_GL") and not os.environ.get("DISPLAY"):
        return []
    try:
        renderer = mujoco.Renderer(model, size[0], size[1])
    except Exception:  # no OSMesa/EGL: the benchmark still writes its figures
        return []
    d = mujoco.MjData(model)
    out = []
    try:
        for q in frames:
            place(d, q)
            mujoco.mj_forward(model, d)
            if aim is not None:
                aim(d, camera)
            renderer.update_scene(d, camera)
            out.append(renderer.render().copy())
    finally:
        renderer.close()
    return out
