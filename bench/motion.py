"""`pliant bench motion`: real clips through the project's own path, with the floor.

Every clip (the bundled ones, the files under ../shared/mocap/ and any
`--clip FILE`) goes `make_source` -> `MethodDriver` -> `MainSimulation`
with the scene's floor at the 2 ms step, once through, for PLIANT and
PD-STRONG. Per clip and method (`clips.<clip>.<method>` in motion.json):

- `resets`: avatar resets of the main simulation (divergence);
- `ff_clamped_steps`: steps whose feedforward hit the avatar's torque limits;
- `fidelity_rad_rms`: main vs tracking simulation, hinges [rad] (PLIANT only);
- `rms_deg`, `max_deg`, `worst_joint`: main vs target, hinges;
- `max_target_jump_rad`: largest change of one target between two steps;
- `sole_min_mm`, `sole_max_mm`: the target's soles (lowest point of the foot
  colliders) above the floor while that foot is planted; `main_sole_*` the same
  for the main simulation's feet;
- `slip_mm_s`, `target_slip_mm_s`: mean horizontal speed of a planted foot
  collider's centre, main and target; `wire_target_slip_mm_s` the target's as
  rounded for the wire (over the same steps; see below);
- `wall_s_per_s`: wall time of input + tracking + main step per simulated second.

A foot is planted (stance, from the target alone) while its target sole is
within `STANCE_HEIGHT` of the floor and its target centre moves slower than
`STANCE_SPEED`, vertical motion included: a foot that comes down at 0.5 m/s
is landing, not planted (counting only the horizontal speed, as before, took
every landing's last 30 mm for a planted foot above the floor, which no
continuous target can avoid; `slip_mm_s` stays horizontal).

The target's feet (stance, soles, `target_slip_mm_s`) are the client's targets
before the wire's rounding (a second `TargetStream` over the same source): the
command's target is on the 2^-11 rad (and m) grid, which moves a foot by up to
about 0.5 mm from one 2 ms step to the next where the input moves it by 0.02 mm.
Over the walk's planted steps the rounded target's feet "moved" at 104 mm/s against
the input's 31, and the stance, read off those speeds, kept the steps where the
rounding happened to be small: the allowance of 20 mm/s over the target was
measured against noise (before this, the walk passed at 61 / 97 mm/s). The main
simulation's feet are the physics' own (its tracker follows the rounded target,
but the physics smooths it). Writes motion.json, motion.png (joint error over
time) and motion_<clip>.png (target beside main at each method's worst moment).
"""

from __future__ import annotations

import hashlib
import json
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import mujoco
import numpy as np
import numpy.typing as npt

from pliant.client.driver import MethodDriver
from pliant.client.motion.pose import MotionSource
from pliant.client.motion.sampling import TargetStream
from pliant.client.sources import make_source
from pliant.server.command import Command
from pliant.server.simulation import MainSimulation
from pliant.shared.avatar import TIMESTEP, AvatarModel, build_avatar
from pliant.shared.config import Method
from pliant.shared.room.model import AvatarEntry
from pliant.shared.room.scene import Scene

Array = npt.NDArray[np.float64]

METHODS = (Method.PLIANT, Method.PD_STRONG)
STANCE_HEIGHT = 0.03  # [m] a target sole below this is on the floor
STANCE_SPEED = 0.25  # [m/s] a target foot slower than this (in 3-D) is planted
FEET = ("leftFoot", "rightFoot")
SOLE_GEOMS = {"leftFoot": ("leftFoot", "leftToes"), "rightFoot": ("rightFoot", "rightToes")}
MOCAP = Path("../shared/mocap")
#: As the performer's client runs PLIANT (`client/player.py`): its tracking servo damps
#: the error velocity, so the tracked feet land where the targets do, on the floor.
USE_TARGET_VELOCITY = True


@dataclass(frozen=True)
class ClipSpec:
    """A clip to run: its name in the report and its `make_source` spec."""

    name: str
    spec: str


def default_clips(mocap: Path = MOCAP) -> list[ClipSpec]:
    """The bundled clips, then every BVH or DeepMimic file under `mocap` not already bundled."""
    from importlib import resources

    from pliant.client.motion.library import CLIPS

    out = [ClipSpec(name, f"clip:{name}") for name in CLIPS]
    seen = set()
    for fname in CLIPS.values():
        with resources.as_file(resources.files("pliant.client") / "clips" / fname) as p:
            seen.add(hashlib.sha256(p.read_bytes()).hexdigest())
    if mocap.is_dir():
        files = sorted(mocap.rglob("*.bvh")) + sorted(mocap.rglob("humanoid3d_*.txt"))
        for p in files:
            if hashlib.sha256(p.read_bytes()).hexdigest() not in seen:
                out.append(file_clip(p))
    return out


def file_clip(path: Path) -> ClipSpec:
    return ClipSpec(path.stem, f"file:{path}")


@dataclass
class _Feet:
    """Sole heights [m] (2,) and centre positions (2, 3) of the two feet of one pose."""

    geoms: list[list[int]]
    centre: list[int]

    @classmethod
    def of(cls, model: mujoco.MjModel, prefix: str) -> _Feet:
        def gid(bone: str) -> int:
            return int(mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, f"{prefix}{bone}_geom"))

        return cls([[gid(b) for b in SOLE_GEOMS[f]] for f in FEET], [gid(f) for f in FEET])

    def soles(self, d: mujoco.MjData, model: mujoco.MjModel) -> Array:
        out = np.empty(2)
        for i, gs in enumerate(self.geoms):
            low = np.inf
            for g in gs:
                r = d.geom_xmat[g].reshape(3, 3)
                low = min(low, float(d.geom_xpos[g, 2] - np.abs(r[2]) @ model.geom_size[g]))
            out[i] = low
        return out

    def centres(self, d: mujoco.MjData) -> Array:
        out: Array = d.geom_xpos[self.centre].copy()
        return out


@dataclass
class Trace:
    """What one run recorded, per step."""

    target: list[Array] = field(default_factory=list)
    main: list[Array] = field(default_factory=list)
    tracking: list[Array] = field(default_factory=list)
    clamped: int = 0
    target_soles: list[Array] = field(default_factory=list)
    main_soles: list[Array] = field(default_factory=list)
    target_feet: list[Array] = field(default_factory=list)
    main_feet: list[Array] = field(default_factory=list)
    input_soles: list[Array] = field(default_factory=list)
    input_feet: list[Array] = field(default_factory=list)


def run_clip(
    avatar: AvatarModel, spec: str, method: Method, seconds: float | None = None
) -> tuple[dict[str, Any], Trace, MainSimulation]:
    """Run one clip (a `make_source` spec) once through, or for at most `seconds`."""
    source = make_source(spec, avatar, loop=False)
    capped = source.duration if seconds is None else min(seconds, source.duration)
    return run_source(avatar, source, method, capped)


def run_source(
    avatar: AvatarModel, source: MotionSource, method: Method, seconds: float | None = None
) -> tuple[dict[str, Any], Trace, MainSimulation]:
    """Run a source for its duration (or `seconds`: a source holds its last pose) under
    one method. -> the metrics (see the module doc), the trace, the main simulation."""
    h = TIMESTEP
    sim = MainSimulation(Scene(), h)
    idx = sim.add_avatar(AvatarEntry(1, avatar, method))
    drv = MethodDriver(avatar, method, source, h, use_target_velocity=USE_TARGET_VELOCITY)
    # the same targets before the wire's rounding: a second stream over the same source,
    # called as the driver calls its own (its first sample at 0, then step by step)
    unrounded = TargetStream(source, avatar, h)
    unrounded.at(0.0)
    sim.reset_avatar(1, drv.initial_qpos)
    duration = source.duration if seconds is None else seconds
    if not np.isfinite(duration):
        raise ValueError("a source without an end needs `seconds`")
    n = max(1, round(duration / h))
    m = sim.model
    feet = _Feet.of(m, idx.entry.prefix)
    ghost = mujoco.MjData(m)
    tr = Trace()
    wall = 0.0
    for _ in range(n):
        t0 = time.perf_counter()
        cmd = drv.next()
        sim.set_command(
            1, Command.check(avatar, cmd.target, cmd.torque, cmd.k_stiff, cmd.target_velocity)
        )
        sim.step()
        wall += time.perf_counter() - t0
        # the state each command led to, against that command's target: read before the
        # step, the avatar was one step (2 ms) behind its target in every figure
        main_q = sim.qpos(1)
        tracking = drv.tracking_qpos
        if cmd.clamped:  # the tracking torque, before the driver clamps it as the server does
            tr.clamped += 1
        tr.target.append(cmd.target)
        tr.main.append(main_q)
        if tracking is not None:
            tr.tracking.append(tracking)
        ghost.qpos[idx.qpos] = cmd.target
        mujoco.mj_kinematics(m, ghost)
        tr.target_soles.append(feet.soles(ghost, m))
        tr.target_feet.append(feet.centres(ghost))
        ghost.qpos[idx.qpos] = main_q
        mujoco.mj_kinematics(m, ghost)
        tr.main_soles.append(feet.soles(ghost, m))
        tr.main_feet.append(feet.centres(ghost))
        ghost.qpos[idx.qpos] = unrounded.at_step(len(tr.target) - 1)[0]
        mujoco.mj_kinematics(m, ghost)
        tr.input_soles.append(feet.soles(ghost, m))
        tr.input_feet.append(feet.centres(ghost))
    metrics = _metrics(avatar, tr, h)
    metrics["resets"] = sim.resets.get(1, 0)
    metrics["wall_s_per_s"] = wall / (n * h)
    metrics["seconds"] = n * h
    return metrics, tr, sim


def _metrics(avatar: AvatarModel, tr: Trace, h: float) -> dict[str, Any]:
    target, main = np.array(tr.target), np.array(tr.main)  # (n, nv)
    err = np.abs(main[:, 3:] - target[:, 3:])  # hinges
    worst = int(np.argmax(err.max(axis=0)))
    jumps = np.abs(np.diff(target[:, 3:], axis=0))
    out: dict[str, Any] = {
        "ff_clamped_steps": tr.clamped,
        "fidelity_rad_rms": None,
        "rms_deg": float(np.degrees(np.sqrt(np.mean(err**2)))),
        "max_deg": float(np.degrees(err.max())),
        "worst_joint": avatar.joint_names[3 + worst],
        "worst_step": int(np.argmax(err.max(axis=1))),
        "max_target_jump_rad": float(jumps.max()) if jumps.size else 0.0,
    }
    if tr.tracking:
        diff = main[:, 3:] - np.array(tr.tracking)[:, 3:]
        out["fidelity_rad_rms"] = float(np.sqrt(np.mean(diff**2)))
    ms = np.array(tr.main_soles)  # (n, 2)
    mf = np.array(tr.main_feet)  # (n, 2, 3)
    # the input's feet, before the wire's rounding: the stance, soles and target slip
    ts, tf = np.array(tr.input_soles), np.array(tr.input_feet)
    t_vel = np.gradient(tf, h, axis=0)  # (n, 2, 3)
    t_speed = np.linalg.norm(t_vel[:, :, :2], axis=2)  # (n, 2) horizontal
    m_speed = np.linalg.norm(np.gradient(mf[:, :, :2], h, axis=0), axis=2)
    w_speed = np.linalg.norm(np.gradient(np.array(tr.target_feet)[:, :, :2], h, axis=0), axis=2)
    planted = (ts < STANCE_HEIGHT) & (np.linalg.norm(t_vel, axis=2) < STANCE_SPEED)
    out["planted_fraction"] = float(planted.mean())
    if planted.any():
        out["sole_min_mm"] = float(1e3 * ts[planted].min())
        out["sole_max_mm"] = float(1e3 * ts[planted].max())
        out["main_sole_min_mm"] = float(1e3 * ms[planted].min())
        out["main_sole_max_mm"] = float(1e3 * ms[planted].max())
        out["slip_mm_s"] = float(1e3 * m_speed[planted].mean())
        out["target_slip_mm_s"] = float(1e3 * t_speed[planted].mean())
        out["wire_target_slip_mm_s"] = float(1e3 * w_speed[planted].mean())
    else:
        for k in ("sole_min_mm", "sole_max_mm", "main_sole_min_mm", "main_sole_max_mm"):
            out[k] = None
        out["slip_mm_s"] = out["target_slip_mm_s"] = out["wire_target_slip_mm_s"] = None
    return out


def run(
    out_dir: Path,
    clips: list[ClipSpec] | None = None,
    seconds: float | None = None,
    frames: bool = True,
) -> dict[str, Any]:
    """Run every clip under PLIANT and PD-STRONG; write motion.json and the pictures."""
    from pliant.bench.motion_plots import plot_errors, render_worst

    avatar = build_avatar()
    out_dir.mkdir(parents=True, exist_ok=True)
    report: dict[str, Any] = {
        "timestep_s": TIMESTEP,
        "stance": {"height_m": STANCE_HEIGHT, "speed_m_s": STANCE_SPEED},
        "clips": {},
    }
    curves: dict[str, dict[str, Array]] = {}
    for clip in clips if clips is not None else default_clips():
        results: dict[str, Any] = {}
        shots: dict[str, tuple[Array, Array]] = {}
        sim: MainSimulation | None = None
        curves[clip.name] = {}
        for method in METHODS:
            metrics, tr, sim = run_clip(avatar, clip.spec, method, seconds)
            metrics["spec"] = clip.spec
            results[method.value] = metrics
            k = metrics["worst_step"]
            shots[method.value] = (tr.target[k], tr.main[k])
            err = np.abs(np.array(tr.main)[:, 3:] - np.array(tr.target)[:, 3:])
            curves[clip.name][method.value] = np.degrees(err.max(axis=1))
        report["clips"][clip.name] = results
        if frames and sim is not None:
            render_worst(out_dir / f"motion_{clip.name}.png", sim, clip.name, shots, results)
    (out_dir / "motion.json").write_text(json.dumps(report, indent=2))
    plot_errors(out_dir / "motion.png", curves, TIMESTEP)
    return report
