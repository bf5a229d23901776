"""Pictures of `pliant bench motion`: joint error over time, and each clip's worst moment."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import mujoco
import numpy as np
import numpy.typing as npt

from pliant.bench.render import images
from pliant.server.simulation import MainSimulation

Array = npt.NDArray[np.float64]


def _images(sim: MainSimulation, poses: list[Array], size: tuple[int, int]) -> list[Any]:
    """RGB images of avatar 1 at each qpos (nv,), camera on its hips; [] without GL."""
    idx = sim.index(1)
    hips = idx.bodies.start
    cam = mujoco.MjvCamera()
    cam.distance, cam.azimuth, cam.elevation = 3.2, 120.0, -12.0

    def place(d: mujoco.MjData, q: Array) -> None:
        d.qpos[idx.qpos] = q

    def aim(d: mujoco.MjData, cam: mujoco.MjvCamera) -> None:
        cam.lookat[:] = [d.xpos[hips, 0], d.xpos[hips, 1], 0.8]

    return images(sim.model, poses, size, cam, place, aim)


def render_worst(
    path: Path,
    sim: MainSimulation,
    clip: str,
    shots: dict[str, tuple[Array, Array]],
    results: dict[str, Any],
) -> None:
    """One row per method: the target beside the main simulation at its worst step."""
    rows = {m: _images(sim, [t, q], (320, 360)) for m, (t, q) in shots.items()}
    rows = {m: r for m, r in rows.items() if r}
    if not rows:
        return
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(len(rows), 2, figsize=(6.4, 3.0 * len(rows)), squeeze=False)
    for r, (method, imgs) in enumerate(rows.items()):
        res = results[method]
        t = res["worst_step"] * 0.002
        for c, (img, what) in enumerate(zip(imgs, ("target", "main"), strict=True)):
            ax = axes[r][c]
            ax.imshow(img)
            ax.set_xticks([])
            ax.set_yticks([])
            ax.set_title(f"{method} {what}, t = {t:.2f} s", fontsize=9)
        axes[r][1].set_xlabel(f"{res['worst_joint']}: {res['max_deg']:.0f} deg off", fontsize=8)
    fig.suptitle(f"{clip}: worst moment (largest joint error)", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def plot_errors(path: Path, curves: dict[str, dict[str, Array]], h: float) -> None:
    """The largest joint error [deg] over time, one panel per clip."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = max(1, len(curves))
    fig, axes = plt.subplots(n, 1, figsize=(9, 1.9 * n + 0.6), squeeze=False)
    for ax, (clip, methods) in zip(axes[:, 0], curves.items(), strict=False):
        for method, err in methods.items():
            ax.plot(np.arange(err.size) * h, err, lw=1.0, label=method)
        ax.set_ylabel(f"{clip}\nmax err [deg]", fontsize=8)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="upper right")
    axes[-1][0].set_xlabel("time [s]")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
