"""`pliant bench tracking`: the paper's Figure 3, the right shoulder on the 5 m/s sweep.

Every method drives one avatar in a main simulation (floor only); the input
is the scripted sweep of section 6.1. Writes tracking.json and tracking.png.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from pliant.bench.metrics import lag_ms, overshoot_deg, rms_deg, settle_s
from pliant.client.driver import MethodDriver
from pliant.client.motion.pose import MotionSource
from pliant.client.motion.scripted import ShoulderSweep
from pliant.server.command import Command
from pliant.server.simulation import MainSimulation
from pliant.shared.avatar import TIMESTEP, AvatarModel, build_avatar
from pliant.shared.config import Method
from pliant.shared.room.model import AvatarEntry
from pliant.shared.room.scene import Scene

Array = npt.NDArray[np.float64]

JOINT = "rightUpperArm_rz"


@dataclass(frozen=True)
class Variant:
    label: str
    method: Method
    use_target_velocity: bool = False


VARIANTS = (
    Variant("ONEWAY", Method.ONEWAY),
    Variant("PD-WEAK", Method.PD_WEAK),
    Variant("PD-STRONG", Method.PD_STRONG),
    Variant("PLIANT", Method.PLIANT),
    Variant("PLIANT+vel", Method.PLIANT, use_target_velocity=True),
)


def run_variant(
    avatar: AvatarModel,
    variant: Variant,
    source: MotionSource,
    seconds: float,
    timestep: float = TIMESTEP,
) -> tuple[Array, Array, Array]:
    """Input and output angle of JOINT per step (and the full output qpos)."""
    sim = MainSimulation(Scene(), timestep)
    sim.add_avatar(AvatarEntry(1, avatar, variant.method))
    drv = MethodDriver(
        avatar, variant.method, source, timestep, use_target_velocity=variant.use_target_velocity
    )
    j = avatar.joint_names.index(JOINT)
    n = round(seconds / timestep)
    inp, out = np.empty(n), np.empty(n)
    qs = np.empty((n, avatar.nv))
    for k in range(n):
        cmd = drv.next()
        sim.set_command(
            1, Command.check(avatar, cmd.target, cmd.torque, cmd.k_stiff, cmd.target_velocity)
        )
        qs[k] = sim.qpos(1)
        inp[k], out[k] = cmd.target[j], qs[k, j]
        sim.step()
    return inp, out, qs


def run(out_dir: Path, hand_speed: float = 5.0) -> dict[str, Any]:
    avatar = build_avatar()
    sweep = ShoulderSweep(avatar.description.skeleton, hand_speed=hand_speed)
    h = TIMESTEP
    start, stop = round(sweep.before / h), round(sweep.stop_time / h)
    window_end = stop + round(0.5 / h)
    results: dict[str, Any] = {}
    curves: dict[str, tuple[Array, Array]] = {}
    for v in VARIANTS:
        inp, out, _ = run_variant(avatar, v, sweep, sweep.duration)
        curves[v.label] = (inp, out)
        results[v.label] = {
            "lag_ms": lag_ms(inp, out, h, start, window_end),
            "overshoot_deg": overshoot_deg(inp, out, stop),
            "settle_s": settle_s(inp, out, h, stop),
            "rms_deg": rms_deg(inp, out),
        }
    report = {
        "joint": JOINT,
        "hand_speed_m_s": hand_speed,
        "timestep_s": h,
        "motion_s": [sweep.before, sweep.stop_time],
        "methods": results,
    }
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "tracking.json").write_text(json.dumps(report, indent=2))
    _plot(out_dir / "tracking.png", curves, h, sweep, results)
    return report


def _plot(
    path: Path,
    curves: dict[str, tuple[Array, Array]],
    h: float,
    sweep: ShoulderSweep,
    results: dict[str, Any],
) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax, axz) = plt.subplots(1, 2, figsize=(12, 4.5), gridspec_kw={"width_ratios": [3, 2]})
    first = next(iter(curves.values()))[0]
    t = np.arange(first.size) * h
    for a, (lo, hi) in ((ax, (0, t[-1])), (axz, (sweep.before - 0.05, sweep.stop_time + 0.45))):
        a.plot(t, np.degrees(first), "k--", lw=2, label="input")
        for label, (_, out) in curves.items():
            r = results[label]
            a.plot(t, np.degrees(out), lw=1.4, label=f"{label} (lag {r['lag_ms']:.0f} ms)")
        a.set_xlim(lo, hi)
        a.set_xlabel("time [s]")
        a.grid(alpha=0.3)
    ax.set_ylabel("right shoulder angle [deg]")
    ax.set_title(f"Right shoulder, hand at {sweep.hand_speed:g} m/s (paper Fig. 3)")
    axz.set_title("zoom on the motion")
    ax.legend(fontsize=8, loc="lower right")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
